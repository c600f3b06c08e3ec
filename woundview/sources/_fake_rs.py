"""A substitute for pyrealsense2's pipeline that replays numpy frames — for tests without a camera.

``FakeRealSense(capture, ...)`` is a ``pipeline_factory`` for
:class:`~woundview.sources.realsense.LiveRealSenseSource`: calling it returns
``(FakePipeline, FakeConfig)`` in place of ``(rs.pipeline(), rs.config())``.
Only the pipeline and the device behind it are substituted: the frames it
hands out are real ``rs.frameset`` objects made by an ``rs.software_device``
and an ``rs.syncer``, so librealsense's alignment and filters run on them as
they would on a camera's.

It can be scripted to fail in the ways a D435 fails (the error texts are
librealsense's):

* ``no_device=True`` — ``start`` raises ``No device connected``;
* ``usb_type="2.1"`` — the device reports a USB 2 link;
  ``resolve_fails=True`` — ``start`` raises ``Couldn't resolve requests``
  (as a USB 2 link does for 640×480 depth+colour at 30 fps);
* ``timeout_after=k`` — after k frame pairs, ``wait_for_frames`` raises
  ``Frame didn't arrive within 5000`` (the camera was unplugged);
* ``stale_after=k, stale_repeats=m`` — after k frame pairs the last frameset is
  handed out again m times (same frame numbers), then the stream goes on.

A requested size other than the capture's cannot be resolved.  A config with
``enable_record_to_file`` gets a real ``.db3`` of the frames delivered, written
when the pipeline stops (as librealsense closes its recording at stop).
"""

from __future__ import annotations

import threading

import numpy as np

from ..types import Capture, RGBDFrame
from .realsense.common import _rs
from .realsense.recorder import _software_camera, _software_frame, write_recording

__all__ = ["FakeRealSense", "FakePipeline", "FakeConfig"]


class FakeConfig:
    """Records what ``rs.config`` would be asked."""

    def __init__(self) -> None:
        self.streams: list[tuple] = []
        self.record_path: str | None = None

    def enable_stream(self, stream, width, height, fmt, fps) -> None:
        self.streams.append((stream, int(width), int(height), fmt, int(fps)))

    def enable_record_to_file(self, path: str) -> None:
        self.record_path = str(path)


class FakeProfile:
    """What ``rs.pipeline_profile`` offers: the device and the stream profiles."""

    def __init__(self, device, profiles: dict) -> None:
        self._device, self._profiles = device, profiles

    def get_device(self):
        return self._device

    def get_stream(self, stream):
        rs = _rs()
        return self._profiles["depth" if stream == rs.stream.depth else "color"]


class FakePipeline:
    def __init__(self, script: FakeRealSense) -> None:
        self.script = script
        self.started = False
        self.stopped = False
        self._delivered: list[RGBDFrame] = []
        self._lock = threading.Lock()

    # -- rs.pipeline

    def start(self, config: FakeConfig | None = None) -> FakeProfile:
        s, rs = self.script, _rs()
        self.config = config = config or FakeConfig()
        if s.no_device:
            raise RuntimeError("No device connected")
        if s.resolve_fails:
            raise RuntimeError("Couldn't resolve requests")
        K = s.capture.intrinsics
        for _stream, w, h, _fmt, _fps in config.streams:
            if (w, h) != (K.width, K.height):
                raise RuntimeError("Couldn't resolve requests")
        info = {
            "name": "Intel RealSense D435 (substitute)",
            "serial_number": s.serial,
            "firmware_version": "5.16.0.1",
            "usb_type_descriptor": s.usb_type,
            "product_line": "D400",
        }
        self._device, parts = _software_camera(rs, K, K, 1.0 / s.capture.depth_scale, info, fps=s.fps)
        self._parts = parts
        self._sync = rs.syncer(4)
        for sensor, profile in parts.values():
            sensor.open(profile)
            sensor.start(self._sync)
        self._keep: list[np.ndarray] = []
        self._stale_sent = 0  # stale repeats handed out
        self._next = 0  # next capture frame to inject
        self._last = None
        self.started = True
        return FakeProfile(self._device, {k: p for k, (_, p) in parts.items()})

    def get_active_profile(self) -> FakeProfile:
        return FakeProfile(self._device, {k: p for k, (_, p) in self._parts.items()})

    def wait_for_frames(self, timeout_ms: int = 5000):
        ok, fs = self.try_wait_for_frames(timeout_ms)
        if not ok:
            raise RuntimeError(f"Frame didn't arrive within {timeout_ms}")
        return fs

    def try_wait_for_frames(self, timeout_ms: int = 5000):
        s = self.script
        if not self.started or self.stopped:
            raise RuntimeError("wait_for_frames cannot be called before start()")
        # what the syncer still holds of frames already sent (at the start it splits the first pair)
        ok, fs = self._sync.try_wait_for_frames(0) if self._next else (False, None)
        if not ok:
            if (
                s.stale_after is not None
                and self._last is not None
                and self._next >= s.stale_after
                and self._stale_sent < s.stale_repeats
            ):
                self._stale_sent += 1
                return True, self._last  # the very same frames again, as a camera going away can send
            if s.timeout_after is not None and self._next >= s.timeout_after:
                return False, None  # unplugged: nothing more comes
            self._inject()
            ok, fs = self._sync.try_wait_for_frames(int(timeout_ms))
            if not ok:
                return False, None
        fs.keep()
        self._last = fs
        return True, fs

    def poll_for_frames(self):
        ok, fs = self.try_wait_for_frames(0)
        return fs if ok else None

    def stop(self) -> None:
        if not self.started or self.stopped:
            raise RuntimeError("stop() cannot be called before start()")
        self.stopped = True
        for sensor, _ in self._parts.values():
            sensor.stop()
            sensor.close()
        if self.config.record_path and self._delivered:
            c = self.script.capture
            write_recording(
                Capture(
                    list(self._delivered),
                    c.intrinsics,
                    depth_scale=c.depth_scale,
                    device={"name": "Intel RealSense D435 (substitute)"},
                ),
                self.config.record_path,
            )

    # -- frames

    def _inject(self) -> None:
        rs, s = _rs(), self.script
        frames = s.capture.frames
        if self._next >= len(frames) and not s.loop:
            return  # nothing more: the wait times out
        f = frames[self._next % len(frames)]
        number = self._next + s.first_frame_number
        ts_ms = 1000.0 * (self._next / s.fps)
        d = np.clip(np.round(f.depth_m.astype(np.float64) * s.capture.depth_scale), 0, 65535).astype(np.uint16)
        c = np.ascontiguousarray(f.color)
        self._keep[:] = self._keep[-8:] + [d, c]  # librealsense reads the buffers after the call returns
        dsensor, dprof = self._parts["depth"]
        csensor, cprof = self._parts["color"]
        dsensor.on_video_frame(_software_frame(rs, dprof, d, ts_ms, number, 1.0 / s.capture.depth_scale))
        csensor.on_video_frame(_software_frame(rs, cprof, c, ts_ms, number))
        self._delivered.append(
            RGBDFrame(
                f.color,
                (d.astype(np.float32) / np.float32(s.capture.depth_scale)),
                index=self._next,
                timestamp_s=ts_ms / 1000.0,
            )
        )
        self._next += 1


class FakeRealSense:
    """A scripted camera; call it for ``(pipeline, config)``.  ``pipelines`` lists every pipeline it made."""

    def __init__(
        self,
        capture: Capture,
        *,
        no_device: bool = False,
        resolve_fails: bool = False,
        usb_type: str = "3.2",
        timeout_after: int | None = None,
        stale_after: int | None = None,
        stale_repeats: int = 0,
        loop: bool = True,
        fps: int = 30,
        serial: str = "000000000001",
        first_frame_number: int = 1,
    ) -> None:
        self.capture = capture
        self.no_device, self.resolve_fails, self.usb_type = no_device, resolve_fails, usb_type
        self.timeout_after, self.stale_after, self.stale_repeats = timeout_after, stale_after, stale_repeats
        self.loop, self.fps, self.serial, self.first_frame_number = loop, fps, serial, first_frame_number
        self.pipelines: list[FakePipeline] = []

    def __call__(self) -> tuple[FakePipeline, FakeConfig]:
        pipe = FakePipeline(self)
        self.pipelines.append(pipe)
        return pipe, FakeConfig()
