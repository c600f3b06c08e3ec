"""Writing RealSense ``.db3`` recordings: a Capture played into an ``rs.software_device`` and ``rs.recorder``."""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ...errors import CaptureError, InputError
from ...types import CameraIntrinsics, Capture
from .common import D435_BASELINE_MM, D435_FPS, _rs

log = logging.getLogger(__package__)  # the package's one logger, "woundview.sources.realsense"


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
