"""Intel RealSense frame sources: recordings (``.db3`` / legacy ``.bag``) and a live D4xx camera.

Every frame is delivered as an :class:`~woundview.types.RGBDFrame`: colour RGB
uint8, depth float32 metres (z16 × the depth scale read from the sensor, 0 =
no reading) aligned to the colour camera, after the RealSense post-processing
filters (disparity → spatial → temporal → disparity⁻¹ → hole filling) unless
``filters=False``.

What touches pyrealsense2 is kept in a few small functions so that the
pipeline substitute of :mod:`woundview.sources._fake_rs` stays honest: the live
source talks to a pipeline and a config made by an injected factory; the
frames it gets back are real ``rs.frameset`` objects (the substitute makes them
with ``rs.software_device``), so alignment and filtering are librealsense's own.

Facts this module relies on (pyrealsense2 2.59, ``shared/docs/libraries.md``
and measured here):

* 2.59 records ROS2 ``.db3`` only; legacy ``.bag`` still plays back.
* Starting playback through ``rs.pipeline`` and calling ``set_real_time(False)``
  afterwards lost 1–5 of the first frames in 6 of 12 runs of a 60-frame file.
  Loading the file with ``rs.context().load_device``, pausing it, switching
  real time off, starting both sensors into an ``rs.syncer`` and only then
  resuming lost none in several hundred playbacks (see ``_frames``).
* The syncer hands out the very first depth and colour frames as two
  one-frame sets (it has not seen both streams yet); :class:`_Pairer` pairs
  them by timestamp so frame 0 is kept.
* ``rs.align`` between two streams with *identical* intrinsics and identity
  extrinsics punches holes in 5 % of the pixels (rounding of the projected
  pixel footprints).  Such depth is already aligned, so alignment is skipped
  for it; any real camera (distinct depth/colour intrinsics) is aligned.
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import sqlite3
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import CaptureError, DeviceError, InputError
from ..types import CameraIntrinsics, Capture, RGBDFrame

log = logging.getLogger(__name__)

__all__ = [
    "write_recording",
    "RecordingSource",
    "LiveRealSenseSource",
    "StreamInterrupted",
    "D435_WIDTH",
    "D435_HEIGHT",
    "D435_FPS",
]

D435_WIDTH, D435_HEIGHT, D435_FPS = 640, 480, 30
D435_BASELINE_MM = 50.0  # the D435's stereo baseline (the "Stereo Baseline" option is in mm)
WAIT_TIMEOUT_MS = 5000  # librealsense's own default for wait_for_frames
MAX_STALE_IN_A_ROW = 30  # one second at 30 fps of the same frame number → the camera is gone
PLAYBACK_STALL_S = 10.0  # no frame and not at the end for this long → the recording is damaged


class StreamInterrupted(DeviceError):
    """A live stream failed part-way; ``partial`` holds the frames so far, marked incomplete."""

    def __init__(self, message: str, partial: Capture | None = None) -> None:
        super().__init__(message)
        self.partial = partial


def _rs():
    """pyrealsense2, with libusb preloaded (a pip-only install lacks the system library)."""
    from .._o3d import preload_libusb

    preload_libusb()
    try:
        import pyrealsense2 as rs
    except ImportError as exc:  # pragma: no cover — a dependency of the package
        raise DeviceError(f"pyrealsense2 cannot be imported ({exc}); install woundview's dependencies") from exc
    return rs


# --------------------------------------------------------------------------------------------- writing


def write_recording(
    capture: Capture, path: str | Path, *, progress: Callable[[str, float], None] | None = None
) -> Path:
    """Write ``capture`` as a RealSense ``.db3`` recording made with ``rs.software_device`` + ``rs.recorder``.

    Depth is stored as z16 in the capture's depth units (``1 / capture.depth_scale``
    metres, 1 mm by default), colour as rgb8; both streams carry the capture's
    intrinsics (depth is already aligned to colour), the frames' timestamps and
    0-based frame numbers.  The file appears under its name only once it is
    complete: it is recorded in a hidden folder beside it and moved into place.
    """
    path = Path(path)
    if path.suffix.lower() != ".db3":
        raise InputError(f"{path}: a RealSense recording written by pyrealsense2 2.57+ must end in .db3")
    if not capture.frames:
        raise InputError(f"{path}: the capture has no frames to record")
    units = 1.0 / capture.depth_scale
    depth_units = []
    for f in capture.frames:
        d = np.round(f.depth_m.astype(np.float64) * capture.depth_scale)
        over = d > 65535
        if over.any():
            log.warning(
                "frame %d: %d depth readings beyond %.1f m cannot be stored as z16; written as 0",
                f.index,
                int(over.sum()),
                65535 * units,
            )
            d[over] = 0
        depth_units.append(d.astype(np.uint16))
    device = {k: v for k, v in capture.device.items() if k in _INFO_KEYS}
    device.setdefault("name", "woundview software camera")
    return _write_db3(
        path,
        [f.color for f in capture.frames],
        depth_units,
        [f.timestamp_s for f in capture.frames],
        capture.intrinsics,
        units,
        device,
        progress=progress,
    )


_INFO_KEYS = ("name", "serial_number", "firmware_version", "usb_type_descriptor", "product_line")


def _rs_intrinsics(rs, K: CameraIntrinsics):
    i = rs.intrinsics()
    i.width, i.height = K.width, K.height
    i.fx, i.fy, i.ppx, i.ppy = K.fx, K.fy, K.cx, K.cy  # both put integer coordinates at pixel centres
    i.model = rs.distortion.none
    i.coeffs = [0.0] * 5
    return i


def _software_camera(
    rs,
    color_K: CameraIntrinsics,
    depth_K: CameraIntrinsics,
    depth_units_m: float,
    device: dict[str, str],
    *,
    fps: int = D435_FPS,
    T_color_depth: np.ndarray | None = None,
    streams: tuple[str, ...] = ("depth", "color"),
):
    """An ``rs.software_device`` with a "Stereo Module" (z16) and an "RGB Camera" (rgb8) → (dev, {stream: (sensor, profile)})."""
    dev = rs.software_device()
    for key, value in device.items():
        dev.register_info(getattr(rs.camera_info, key), str(value))
    out = {}
    if "depth" in streams:
        sensor = dev.add_sensor("Stereo Module")
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid = rs.stream.depth, 0, 0
        vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = depth_K.width, depth_K.height, fps, 2, rs.format.z16
        vs.intrinsics = _rs_intrinsics(rs, depth_K)
        profile = sensor.add_video_stream(vs)
        # without it the depth scale is missing on playback
        sensor.add_read_only_option(rs.option.depth_units, float(depth_units_m))
        # without it rs.disparity_transform passes z16 through unchanged, and the spatial filter then
        # works on integer depth and biases a tilted plane by +4 mm (measured; 0 mm in disparity)
        sensor.add_read_only_option(rs.option.stereo_baseline, D435_BASELINE_MM)
        out["depth"] = (sensor, profile)
    if "color" in streams:
        sensor = dev.add_sensor("RGB Camera")
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid = rs.stream.color, 0, 1
        vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = color_K.width, color_K.height, fps, 3, rs.format.rgb8
        vs.intrinsics = _rs_intrinsics(rs, color_K)
        out["color"] = (sensor, sensor.add_video_stream(vs))
    if len(out) == 2:
        T = np.eye(4) if T_color_depth is None else np.asarray(T_color_depth, float)
        ext = rs.extrinsics()
        ext.rotation = [float(v) for v in T[:3, :3].T.reshape(-1)]  # librealsense stores it column-major
        ext.translation = [float(v) for v in T[:3, 3]]
        out["depth"][1].register_extrinsics_to(out["color"][1], ext)  # else rs.align fails on playback
        dev.create_matcher(rs.matchers.dlr_c)
    return dev, out


def _software_frame(
    rs, profile, pixels: np.ndarray, timestamp_ms: float, number: int, depth_units_m: float | None = None
):
    f = rs.software_video_frame()
    f.pixels = pixels
    f.bpp = pixels.itemsize * (pixels.shape[2] if pixels.ndim == 3 else 1)
    f.stride = f.bpp * pixels.shape[1]
    f.timestamp = float(timestamp_ms)
    f.domain = rs.timestamp_domain.hardware_clock
    f.frame_number = int(number)
    f.profile = profile.as_video_stream_profile()
    if depth_units_m is not None:
        f.depth_units = float(depth_units_m)
    return f


def _write_db3(
    path: Path,
    colors: list[np.ndarray],
    depths: list[np.ndarray],
    timestamps_s: list[float],
    color_K: CameraIntrinsics,
    depth_units_m: float,
    device: dict[str, str],
    *,
    depth_K: CameraIntrinsics | None = None,
    T_color_depth: np.ndarray | None = None,
    streams: tuple[str, ...] = ("depth", "color"),
    progress=None,
) -> Path:
    """The recorder itself (also used by the tests for recordings a Capture cannot describe)."""
    rs = _rs()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmpdir = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent))
    tmp = tmpdir / path.name
    t0 = time.perf_counter()
    try:
        dev, parts = _software_camera(
            rs, color_K, depth_K or color_K, depth_units_m, device, T_color_depth=T_color_depth, streams=streams
        )
        recorder = rs.recorder(str(tmp), dev)  # must exist before sensor.open to record the streams
        for sensor, profile in parts.values():
            sensor.open(profile)
        # a frame queue larger than the capture: nothing is dropped while the recorder writes
        sink = rs.frame_queue(max(16, 2 * len(colors) + 2))
        for sensor, _ in parts.values():
            sensor.start(sink)
        keep = []  # librealsense reads the numpy buffers after on_video_frame returns
        n = len(colors)
        for i in range(n):
            ts = timestamps_s[i] * 1000.0
            if "depth" in parts:
                d = np.ascontiguousarray(depths[i], dtype=np.uint16)
                keep.append(d)
                parts["depth"][0].on_video_frame(_software_frame(rs, parts["depth"][1], d, ts, i, depth_units_m))
            if "color" in parts:
                c = np.ascontiguousarray(colors[i], dtype=np.uint8)
                keep.append(c)
                parts["color"][0].on_video_frame(_software_frame(rs, parts["color"][1], c, ts, i))
            if progress:
                progress("writing recording", (i + 1) / n)
        for sensor, _ in parts.values():
            sensor.stop()
        for sensor, _ in parts.values():
            sensor.close()
        del recorder, sink  # deleting the recorder closes the file
        del dev, parts
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except RuntimeError as exc:
        raise CaptureError(f"{path}: could not write the recording ({exc})") from exc
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
    log.info("wrote %s: %d frames in %.2f s", path, len(colors), time.perf_counter() - t0)
    return path


# --------------------------------------------------------------------------------------------- frames


def _intrinsics(video_profile) -> CameraIntrinsics:
    i = video_profile.as_video_stream_profile().get_intrinsics()
    if any(abs(c) > 1e-9 for c in i.coeffs):
        log.warning(
            "stream %s has lens distortion %s (%s) that woundview ignores",
            video_profile.stream_name(),
            i.model,
            list(i.coeffs),
        )
    return CameraIntrinsics(int(i.width), int(i.height), float(i.fx), float(i.fy), float(i.ppx), float(i.ppy))


def _same_camera(rs, depth_profile, color_profile) -> bool:
    """True when depth already lies in the colour camera (same intrinsics, identity extrinsics)."""
    a = depth_profile.as_video_stream_profile().get_intrinsics()
    b = color_profile.as_video_stream_profile().get_intrinsics()
    same_K = (a.width, a.height) == (b.width, b.height) and all(
        abs(x - y) < 1e-6 for x, y in ((a.fx, b.fx), (a.fy, b.fy), (a.ppx, b.ppx), (a.ppy, b.ppy))
    )
    try:
        e = depth_profile.get_extrinsics_to(color_profile)
    except RuntimeError:
        return False
    identity = np.allclose(np.asarray(e.rotation), np.eye(3).reshape(-1), atol=1e-9) and np.allclose(
        np.asarray(e.translation), 0.0, atol=1e-9
    )
    return same_K and identity


_COLOR_CONVERSIONS = {
    "rgb8": None,
    "bgr8": "COLOR_BGR2RGB",
    "rgba8": "COLOR_RGBA2RGB",
    "bgra8": "COLOR_BGRA2RGB",
    "yuyv": "COLOR_YUV2RGB_YUYV",
}


class _FrameMaker:
    """Filters, aligns and converts real ``rs.frameset`` objects into RGBDFrame."""

    def __init__(self, rs, depth_profile, color_profile, depth_scale_m: float, *, filters: bool, where: str) -> None:
        self.rs = rs
        self.where = where
        self.depth_scale = np.float32(depth_scale_m)
        self.filters = []
        if filters:
            self.filters = [
                rs.disparity_transform(True),
                rs.spatial_filter(),
                rs.temporal_filter(),
                rs.disparity_transform(False),
                rs.hole_filling_filter(),
            ]
        self._checked = False
        self.align = None if _same_camera(rs, depth_profile, color_profile) else rs.align(rs.stream.color)
        fmt = color_profile.format().name
        if fmt not in _COLOR_CONVERSIONS:
            raise CaptureError(
                f"{where}: colour stream format {fmt} is not supported "
                f"(expected one of {', '.join(_COLOR_CONVERSIONS)})"
            )
        self.color_conversion = _COLOR_CONVERSIONS[fmt]

    def _check_disparity(self, depth_frame) -> None:
        """Drop the spatial filter when depth cannot become disparity (no stereo baseline known)."""
        rs = self.rs
        if self.filters[0].process(depth_frame).get_profile().format() == rs.format.disparity32:
            return
        log.warning(
            "%s: the depth stream has no stereo baseline, so depth cannot be turned into disparity; "
            "the spatial filter is skipped (on raw z16 depth it biases slopes by millimetres)",
            self.where,
        )
        self.filters = [f for f in self.filters if not isinstance(f, (rs.disparity_transform, rs.spatial_filter))]

    def _color_array(self, color) -> np.ndarray:
        rgb = np.asanyarray(color.get_data())
        if self.color_conversion is not None:
            import cv2

            rgb = cv2.cvtColor(rgb, getattr(cv2, self.color_conversion))
        return np.array(rgb, dtype=np.uint8, copy=True)

    def _depth_array(self, depth) -> np.ndarray:
        return np.asanyarray(depth.get_data()).astype(np.float32) * self.depth_scale

    def half(self, frame) -> _Half | None:
        """A lone frame → its numpy data now (holding the rs frame itself until its partner came crashed
        the process when playback ended); None when it cannot be used without a frameset (alignment)."""
        rs = self.rs
        if self.align is not None:
            return None
        is_depth = frame.get_profile().stream_type() == rs.stream.depth
        if is_depth:
            if self.filters and not self._checked:
                self._checked = True
                self._check_disparity(frame)
            for f in self.filters:  # the filters take a lone depth frame as well as a frameset
                frame = f.process(frame)
        data = self._depth_array(frame) if is_depth else self._color_array(frame)
        return _Half(is_depth, data, frame.get_timestamp(), frame.get_frame_number())

    def __call__(self, pair, index: int) -> RGBDFrame:
        """A frameset, or a (depth, colour) tuple of halves → RGBDFrame."""
        if isinstance(pair, tuple):
            depth, color = pair
            depth_m, rgb, ts_ms = depth.data, color.data, color.timestamp_ms
        else:
            fs = pair
            if self.filters and not self._checked:
                self._checked = True
                self._check_disparity(fs.get_depth_frame())
            for f in self.filters:
                fs = f.process(fs).as_frameset()
            if self.align is not None:
                fs = self.align.process(fs)
            d, c = fs.get_depth_frame(), fs.get_color_frame()
            depth_m, rgb, ts_ms = self._depth_array(d), self._color_array(c), c.get_timestamp()
        if rgb.shape[:2] != depth_m.shape:  # rs.align always gives depth the colour size; a bug if not
            raise CaptureError(
                f"{self.where}: frame {index}: colour {rgb.shape[1]}x{rgb.shape[0]} and aligned "
                f"depth {depth_m.shape[1]}x{depth_m.shape[0]} differ"
            )
        return RGBDFrame(rgb, depth_m, index=index, timestamp_s=ts_ms / 1000.0, name=f"{index:06d}")


class _Half:
    """The numpy data of one lone depth or colour frame."""

    def __init__(self, is_depth: bool, data: np.ndarray, timestamp_ms: float, number: int) -> None:
        self.is_depth, self.data, self.timestamp_ms, self.number = is_depth, data, timestamp_ms, number

    def get_frame_number(self) -> int:
        return self.number


class _Pairer:
    """Turn syncer output into depth+colour pairs: an ``rs.frameset`` or a ``(depth, colour)`` tuple of halves.

    At the start a syncer emits one-frame sets (it has not yet seen both
    streams): a lone depth or colour frame is turned into numpy at once and
    held until its partner comes (timestamps within half a frame period).
    (Joining two lone frames into a composite with an ``rs.processing_block``,
    or keeping the lone rs frame, crashed the process when playback ended.)
    """

    def __init__(self, rs, fps: float, maker: _FrameMaker) -> None:
        self.rs = rs
        self.maker = maker
        self.tolerance_ms = 500.0 / max(fps, 1.0)
        self.held: _Half | None = None
        self.dropped = 0  # lone frames that never found a partner

    def release(self) -> None:
        self.held = None

    def __call__(self, frameset):
        rs = self.rs
        fs = frameset.as_frameset()
        if fs.get_depth_frame() and fs.get_color_frame():
            if self.held is not None:
                log.debug("dropped an unpaired frame %d", self.held.number)
                self.held = None
                self.dropped += 1
            return fs
        lone = None
        for f in fs:
            if f.get_profile().stream_type() in (rs.stream.depth, rs.stream.color):
                lone = self.maker.half(f)
                if lone is None:
                    self.dropped += 1
        del fs, frameset
        if lone is None:
            return None
        held, self.held = self.held, None
        if (
            held is not None
            and held.is_depth != lone.is_depth
            and abs(held.timestamp_ms - lone.timestamp_ms) <= self.tolerance_ms
        ):
            return (held, lone) if held.is_depth else (lone, held)
        if held is not None:
            log.debug("dropped an unpaired frame %d", held.number)
            self.dropped += 1
        self.held = lone
        return None


def _device_info(rs, device) -> dict[str, str]:
    out = {}
    for key, field in (
        ("name", "name"),
        ("serial_number", "serial_number"),
        ("firmware_version", "firmware_version"),
        ("usb_type", "usb_type_descriptor"),
        ("product_line", "product_line"),
    ):
        info = getattr(rs.camera_info, field)
        try:
            if device.supports(info):
                out[key] = str(device.get_info(info))
        except RuntimeError:
            pass
    return out


def _check_depth(frames: list[RGBDFrame], where: str) -> None:
    if frames and all(not np.any(f.depth_m > 0) for f in frames):
        raise CaptureError(f"{where}: every depth frame is all zeros (no depth readings)")


def _masks_beside(path: Path, frames: list[RGBDFrame]) -> dict[int, np.ndarray]:
    mdir = path.parent / "masks"
    if not mdir.is_dir():
        return {}
    from .folder import load_masks_dir

    return load_masks_dir(mdir, frames)


# --------------------------------------------------------------------------------------------- recordings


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


def _units_per_metre(scale_m: float) -> float:
    """RealSense's metres-per-unit → Open3D's units-per-metre; 0.001 is stored as float32 0.0010000000475."""
    u = 1.0 / scale_m
    return float(round(u)) if abs(u - round(u)) < 1e-3 * u else u


# --------------------------------------------------------------------------------------------- live camera


def _default_pipeline_factory():
    rs = _rs()
    return rs.pipeline(), rs.config()


class LiveRealSenseSource:
    """A live D4xx camera: depth and colour at ``width``×``height``, ``fps``, depth aligned to colour.

    ``pipeline_factory()`` returns ``(pipeline, config)`` — by default
    ``(rs.pipeline(), rs.config())``; tests pass the substitute of
    :mod:`woundview.sources._fake_rs`.  ``record_to`` (a ``.db3`` path) records
    the raw streams; a recording cut short by a failure is renamed
    ``NAME.incomplete.db3`` and never appears under the asked name.
    ``warmup_frames`` are read and dropped at the start while auto-exposure settles.
    A USB 2 link is refused unless ``allow_usb2`` (then it only warns).
    """

    kind = "realsense"

    def __init__(
        self,
        *,
        filters: bool = True,
        width: int = D435_WIDTH,
        height: int = D435_HEIGHT,
        fps: int = D435_FPS,
        record_to: str | Path | None = None,
        pipeline_factory: Callable[[], tuple[Any, Any]] | None = None,
        warmup_frames: int = 15,
        allow_usb2: bool = False,
        max_stale: int = MAX_STALE_IN_A_ROW,
        **_ignored,
    ) -> None:
        self.filters, self.width, self.height, self.fps = filters, int(width), int(height), int(fps)
        self.record_to = None if record_to is None else Path(record_to)
        if self.record_to is not None:
            if self.record_to.suffix.lower() != ".db3":
                raise InputError(f"{self.record_to}: a RealSense recording must end in .db3")
            if not self.record_to.parent.is_dir():
                raise InputError(f"{self.record_to.parent}: the folder for the recording does not exist")
        self.factory = pipeline_factory or _default_pipeline_factory
        self.warmup_frames, self.allow_usb2, self.max_stale = int(warmup_frames), allow_usb2, int(max_stale)
        self._pipe = None
        self._recording_tmp: Path | None = None
        self.incomplete_recording: Path | None = None  # where a recording cut short by a failure was kept
        self.metadata: dict[str, str] = {}
        self.intrinsics = CameraIntrinsics(self.width, self.height, 1.0, 1.0, 0.0, 0.0)  # replaced at start
        self.start()

    # -- the part that talks to the pipeline

    def start(self) -> None:
        if self._pipe is not None:
            return
        rs = _rs()
        pipe, cfg = self.factory()
        cfg.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        cfg.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        if self.record_to is not None:
            self._recording_tmp = self.record_to.with_name(f".{self.record_to.stem}.recording.db3")
            cfg.enable_record_to_file(str(self._recording_tmp))
        try:
            profile = pipe.start(cfg)
        except RuntimeError as exc:
            raise DeviceError(self._start_message(str(exc))) from exc
        try:
            device = profile.get_device()
            self.metadata = _device_info(rs, device)
            usb = self.metadata.get("usb_type", "")
            if usb.startswith("2"):
                msg = (
                    f"RealSense camera {self.metadata.get('serial_number', '')} is on a USB {usb} link: "
                    f"the D435 cannot stream {self.width}x{self.height} depth and colour at {self.fps} fps "
                    f"reliably over USB 2 — plug it into a USB 3 port with a USB 3 cable"
                )
                if not self.allow_usb2:
                    raise DeviceError(msg)
                log.warning("%s (continuing: allow_usb2 is set)", msg)
            self.depth_scale_m = float(device.first_depth_sensor().get_depth_scale())
            dprof, cprof = profile.get_stream(rs.stream.depth), profile.get_stream(rs.stream.color)
            self.intrinsics = _intrinsics(cprof)
            self._make = _FrameMaker(
                rs, dprof, cprof, self.depth_scale_m, filters=self.filters, where="RealSense camera"
            )
            self._pair = _Pairer(rs, self.fps, self._make)
        except Exception:
            self._stop(pipe, complete=False)
            raise
        if self.record_to is not None:
            self.metadata["recording"] = str(self.record_to)
        self._pipe = pipe
        self._last_numbers = None
        self._stale = 0
        self._warm = 0

    def _start_message(self, msg: str) -> str:
        if "No device connected" in msg:
            return "no RealSense camera found (No device connected): plug in the camera and try again"
        if "resolve" in msg.lower():
            return (
                f"the camera cannot stream {self.width}x{self.height} depth and colour at {self.fps} fps "
                f"({msg}); this usually means a USB 2 port or cable — use a USB 3 port and cable"
            )
        return f"the RealSense camera could not start: {msg}"

    def _next_frameset(self):
        """The next fresh depth+colour frameset; DeviceError when the camera is gone or stale."""
        while True:
            try:
                fs = self._pipe.wait_for_frames(WAIT_TIMEOUT_MS)
            except RuntimeError as exc:
                raise DeviceError(
                    f"the RealSense camera stopped sending frames ({exc}); "
                    f"it was probably unplugged or its USB link failed"
                ) from exc
            fs = self._pair(fs)
            if fs is None:
                continue
            depth, color = fs if isinstance(fs, tuple) else (fs.get_depth_frame(), fs.get_color_frame())
            numbers = (depth.get_frame_number(), color.get_frame_number())
            if numbers == self._last_numbers:
                self._stale += 1
                if self._stale >= self.max_stale:
                    raise DeviceError(
                        f"the RealSense camera sent frame {numbers[1]} {self._stale + 1} times "
                        f"in a row (stale frames: unplugged or a stalled USB link)"
                    )
                continue
            self._stale = 0
            self._last_numbers = numbers
            return fs

    def _stop(self, pipe, *, complete: bool) -> Path | None:
        try:
            pipe.stop()
        except RuntimeError as exc:
            log.debug("pipeline stop: %s", exc)
        kept = None
        tmp, self._recording_tmp = self._recording_tmp, None
        if tmp is not None and tmp.exists():
            kept = self.record_to if complete else self.record_to.with_name(f"{self.record_to.stem}.incomplete.db3")
            os.replace(tmp, kept)
            (log.info if complete else log.warning)("recording kept as %s", kept)
        return kept

    # -- the FrameSource protocol

    def __iter__(self) -> Iterator[RGBDFrame]:
        self.start()
        index = 0
        while self._pipe is not None:
            try:
                fs = self._next_frameset()
            except DeviceError:
                pipe, self._pipe = self._pipe, None
                self.incomplete_recording = self._stop(pipe, complete=False)
                raise
            if self._warm < self.warmup_frames:
                self._make(fs, 0)  # through the filters, so the temporal filter settles too
                self._warm += 1
                continue
            yield self._make(fs, index)
            index += 1

    def read_capture(self, progress=None, max_frames: int | None = None) -> Capture:
        n = D435_FPS * 3 if max_frames is None else int(max_frames)
        if n <= 0:
            raise InputError(f"max_frames: expected a positive number of frames, got {max_frames}")
        frames: list[RGBDFrame] = []
        try:
            for f in self:
                frames.append(f)
                if progress:
                    progress("capturing", len(frames) / n)
                if len(frames) >= n:
                    break
        except DeviceError as exc:
            kept = self.incomplete_recording
            where = f"; the partial recording is {kept}" if kept else ""
            partial = None
            if frames:
                partial = Capture(
                    frames,
                    self.intrinsics,
                    source_kind=self.kind,
                    source_path="realsense",
                    depth_scale=_units_per_metre(self.depth_scale_m),
                    device=dict(self.metadata),
                    complete=False,
                )
            raise StreamInterrupted(
                f"{exc} — capture aborted after {len(frames)} of {n} frames, not kept as complete{where}", partial
            ) from exc
        self.close()
        _check_depth(frames, "RealSense camera")
        return Capture.read_from(
            self, frames, path=str(self.record_to or "realsense"), depth_scale=_units_per_metre(self.depth_scale_m)
        )

    def close(self) -> None:
        pipe, self._pipe = self._pipe, None
        if pipe is not None:
            self._stop(pipe, complete=True)
