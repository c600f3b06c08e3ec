"""A live D4xx camera: :class:`LiveRealSenseSource`, and :class:`StreamInterrupted` when its stream fails part-way."""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from ...errors import DeviceError, InputError
from ...types import CameraIntrinsics, Capture, RGBDFrame
from .common import (
    D435_FPS,
    D435_HEIGHT,
    D435_WIDTH,
    MAX_STALE_IN_A_ROW,
    WAIT_TIMEOUT_MS,
    _check_depth,
    _device_info,
    _intrinsics,
    _rs,
    _units_per_metre,
)
from .frames import _FrameMaker, _Pairer

log = logging.getLogger(__package__)  # the package's one logger, "woundview.sources.realsense"


class StreamInterrupted(DeviceError):
    """A live stream failed part-way; ``partial`` holds the frames so far, marked incomplete."""

    def __init__(self, message: str, partial: Capture | None = None) -> None:
        super().__init__(message)
        self.partial = partial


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
