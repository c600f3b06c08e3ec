"""Reading RealSense recordings (``.db3`` / legacy ``.bag``): :class:`RecordingSource`."""

from __future__ import annotations

import logging
import math
import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ...errors import CaptureError
from ...types import Capture, RGBDFrame
from .common import PLAYBACK_STALL_S, _check_depth, _device_info, _intrinsics, _rs, _units_per_metre
from .frames import _FrameMaker, _Pairer

log = logging.getLogger(__package__)  # the package's one logger, "woundview.sources.realsense"


def _masks_beside(path: Path, frames: list[RGBDFrame]) -> dict[int, np.ndarray]:
    mdir = path.parent / "masks"
    if not mdir.is_dir():
        return {}
    from ..folder import load_masks_dir

    return load_masks_dir(mdir, frames)


def _db3_check(path: Path) -> int:
    """Check a ``.db3`` file with SQLite before librealsense sees it → number of colour frames.

    A truncated SQLite file can open and then fail half-way through playback in
    librealsense's reader thread, which ends the stream early without an error.
    """
    uri = f"file:{path.resolve()}?mode=ro&immutable=1"
    try:
        con = sqlite3.connect(uri, uri=True)
    except sqlite3.Error as exc:
        raise CaptureError(f"{path}: not a readable .db3 recording ({exc})") from exc
    try:
        ok = con.execute("PRAGMA quick_check").fetchone()[0]
        if ok != "ok":
            raise CaptureError(f"{path}: the recording is damaged or truncated (SQLite: {ok})")
        rows = con.execute(
            "SELECT t.name, COUNT(*) FROM messages m JOIN topics t ON m.topic_id = t.id GROUP BY t.name"
        ).fetchall()
    except sqlite3.DatabaseError as exc:
        raise CaptureError(f"{path}: the recording is damaged or truncated ({exc})") from exc
    finally:
        con.close()
    counts = {name: n for name, n in rows}
    color = sum(n for name, n in counts.items() if "/Color_" in name and "/image/data" in name)
    depth = sum(n for name, n in counts.items() if "/Depth_" in name and "/image/data" in name)
    if depth == 0:
        raise CaptureError(f"{path}: the recording has no depth frames")
    if color == 0:
        raise CaptureError(f"{path}: the recording has no colour frames")
    return color


class RecordingSource:
    """A RealSense ``.db3`` (or legacy ``.bag``) recording, played back as fast as it can be processed."""

    kind = "recording"

    def __init__(self, path: str | Path, *, filters: bool = True, **_ignored) -> None:
        self.path = Path(path)
        self.filters = filters
        if not self.path.exists():
            raise CaptureError(f"{self.path}: recording not found")
        if not self.path.is_file():
            raise CaptureError(f"{self.path}: not a file (expected a .db3 or .bag recording)")
        if self.path.stat().st_size == 0:
            raise CaptureError(f"{self.path}: the recording is empty (0 bytes)")
        self.frame_count: int | None = _db3_check(self.path) if self.path.suffix.lower() == ".db3" else None
        rs = _rs()
        dev, depth, color = self._load(rs)
        try:
            self.intrinsics = _intrinsics(color[1])
            self.depth_scale_m = float(depth[0].as_depth_sensor().get_depth_scale())
            self.fps = float(color[1].fps())
            self.metadata = _device_info(rs, dev)
            self.metadata["recording"] = str(self.path)
        finally:
            del dev, depth, color
        if not (math.isfinite(self.depth_scale_m) and self.depth_scale_m > 0):
            raise CaptureError(f"{self.path}: the recording's depth scale is {self.depth_scale_m} (expected > 0)")

    def _load(self, rs):
        """Open the file → (playback device, (depth sensor, profile), (colour sensor, profile))."""
        try:
            dev = rs.context().load_device(str(self.path))
        except RuntimeError as exc:
            msg = str(exc)
            hint = (
                " (truncated or not closed when it was recorded)"
                if ("ros reader" in msg or "unindexed" in msg.lower() or "malformed" in msg)
                else ""
            )
            raise CaptureError(f"{self.path}: not a readable RealSense recording{hint}: {msg}") from exc
        found = {}
        for sensor in dev.query_sensors():
            for p in sensor.get_stream_profiles():
                st = p.stream_type()
                if st == rs.stream.depth and p.format() == rs.format.z16 and "depth" not in found:
                    found["depth"] = (sensor, p)
                elif st == rs.stream.color and "color" not in found:
                    found["color"] = (sensor, p)
        for stream, word in (("depth", "depth"), ("color", "colour")):
            if stream not in found:
                raise CaptureError(f"{self.path}: the recording has no {word} stream")
        return dev, found["depth"], found["color"]

    def __iter__(self) -> Iterator[RGBDFrame]:
        yield from self._frames(None)

    def _frames(self, progress, max_frames: int | None = None) -> Iterator[RGBDFrame]:
        rs = _rs()
        dev, (dsensor, dprof), (csensor, cprof) = self._load(rs)
        playback = dev.as_playback()
        # Paused while the sensors start one after the other: else the frames the file holds for the
        # second sensor before it listens are lost (in 1 of 6 playbacks of a 60-frame file, in half of those
        # of a 2-frame file).  Paused while still in real time: pausing after set_real_time(False) can
        # deadlock (librealsense issue 12518).  Even so, resume() now and then takes 10 s (about 1 playback
        # in 40 here) — a librealsense wait we cannot shorten; nothing is lost.
        playback.pause()
        playback.set_real_time(False)  # before the sensors start: every frame, as fast as we take them
        sync = rs.syncer(2)
        sensors = [dsensor] if dsensor == csensor else [dsensor, csensor]
        make = _FrameMaker(rs, dprof, cprof, self.depth_scale_m, filters=self.filters, where=str(self.path))
        pair = _Pairer(rs, self.fps, make)
        duration_ns = max(1, int(playback.get_duration().total_seconds() * 1e9))
        index = 0
        try:
            if len(sensors) == 1:
                dsensor.open([dprof, cprof])
            else:
                dsensor.open(dprof)
                csensor.open(cprof)
            for s in sensors:
                s.start(sync)
            t = time.monotonic()
            playback.resume()  # only now, with both sensors listening: nothing is lost at the start
            if time.monotonic() - t > 1.0:
                log.info("%s: librealsense took %.1f s to resume playback", self.path, time.monotonic() - t)
            idle_since = time.monotonic()
            while max_frames is None or index < max_frames:
                ok, fs = sync.try_wait_for_frames(200)
                if not ok:
                    if playback.current_status() == rs.playback_status.stopped:
                        ok, fs = sync.try_wait_for_frames(300)  # drain what the syncer still holds
                        if not ok:
                            break
                    elif time.monotonic() - idle_since > PLAYBACK_STALL_S:
                        raise CaptureError(
                            f"{self.path}: playback stalled after {index} frames (the recording may be damaged)"
                        )
                    else:
                        continue
                idle_since = time.monotonic()
                fs = pair(fs)
                if fs is None:
                    continue
                if index == 0 and pair.dropped:
                    log.warning("%s: %d frame(s) without a partner at the start were dropped", self.path, pair.dropped)
                yield make(fs, index)
                index += 1
                if progress:
                    frac = index / self.frame_count if self.frame_count else playback.get_position() / duration_ns
                    progress("reading recording", min(1.0, frac))
        finally:
            pair.release()
            _stop_playback(rs, playback, sync, sensors)
            del make, pair, sync, playback, dev  # frames, then sensors, then the device
        if index == 0:
            raise CaptureError(f"{self.path}: the recording gave no frames with both depth and colour")

    def read_capture(self, progress=None, max_frames: int | None = None) -> Capture:
        t0 = time.perf_counter()
        frames = list(self._frames(progress, max_frames))
        _check_depth(frames, str(self.path))
        log.info(
            "read %s: %d frames in %.2f s (filters %s)",
            self.path,
            len(frames),
            time.perf_counter() - t0,
            "on" if self.filters else "off",
        )
        if self.frame_count and max_frames is None and len(frames) < self.frame_count:
            log.warning("%s: %d of %d frames had both depth and colour", self.path, len(frames), self.frame_count)
        return Capture.read_from(
            self, frames, depth_scale=_units_per_metre(self.depth_scale_m), masks=_masks_beside(self.path, frames)
        )

    def close(self) -> None:
        pass


def _stop_playback(rs, playback, sync, sensors) -> None:
    """Stop a playback that may be part-way through the file.

    Without real time the reader thread waits for room in the syncer's queue;
    ``sensor.stop()`` then waits for the reader: a deadlock (seen when stopping
    early).  Back in real time the reader drops instead of waiting.
    """
    try:
        playback.set_real_time(True)
    except RuntimeError:
        pass
    while sync.poll_for_frames():  # let a reader blocked on the full queue finish its frame
        pass
    for s in sensors:
        try:
            s.stop()
            s.close()
        except RuntimeError:
            pass
