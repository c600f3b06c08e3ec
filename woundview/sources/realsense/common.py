"""What the RealSense recorder, recording reader and live source share: pyrealsense2 itself (:func:`_rs`),
the D435's stream settings and limits, and the small readers of a device's intrinsics and information."""

from __future__ import annotations

import logging

import numpy as np

from ...errors import CaptureError, DeviceError
from ...types import CameraIntrinsics, RGBDFrame

log = logging.getLogger(__package__)  # the package's one logger, "woundview.sources.realsense"

D435_WIDTH, D435_HEIGHT, D435_FPS = 640, 480, 30
D435_BASELINE_MM = 50.0  # the D435's stereo baseline (the "Stereo Baseline" option is in mm)
WAIT_TIMEOUT_MS = 5000  # librealsense's own default for wait_for_frames
MAX_STALE_IN_A_ROW = 30  # one second at 30 fps of the same frame number → the camera is gone
PLAYBACK_STALL_S = 10.0  # no frame and not at the end for this long → the recording is damaged


def _rs():
    """pyrealsense2, with libusb preloaded (a pip-only install lacks the system library)."""
    from ..._o3d import preload_libusb

    preload_libusb()
    try:
        import pyrealsense2 as rs
    except ImportError as exc:  # pragma: no cover — a dependency of the package
        raise DeviceError(f"pyrealsense2 cannot be imported ({exc}); install woundview's dependencies") from exc
    return rs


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


def _units_per_metre(scale_m: float) -> float:
    """RealSense's metres-per-unit → Open3D's units-per-metre; 0.001 is stored as float32 0.0010000000475."""
    u = 1.0 / scale_m
    return float(round(u)) if abs(u - round(u)) < 1e-3 * u else u
