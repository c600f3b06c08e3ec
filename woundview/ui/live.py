"""What the live view shows, as plain functions on arrays: a decimated point cloud, the overlay, capture hints;
and :class:`LiveFeed`, the threads that hand the camera's frames to the controller.

Nothing here imports viser: the controller calls these on each frame and
the viser layer only draws what they return.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InputError
from ..keyframes import laplacian_variance
from ..protocol import WORKING_DISTANCE_M
from ..types import CameraIntrinsics

log = logging.getLogger(__name__)

#: Each point costs 12 bytes (float32 x, y, z) + 3 bytes (RGB) on the wire.
BYTES_PER_POINT = 15


@dataclass(frozen=True)
class LiveConfig:
    """How much of the camera stream each client gets."""

    #: points per live update; 6000 points × 15 B × 15 /s ≈ 1.35 MB/s per client, inside the ~2 MB/s Wi-Fi budget
    point_budget: int = 6000
    #: live point-cloud updates per second (the issue asks for ≥ 10); a 30 fps camera gives every 2nd frame
    cloud_hz: float = 15.0
    #: colour image + segmentation overlay refreshes per second (its own, slower rate)
    image_hz: float = 2.0
    #: width of the colour image sent to clients (pixels)
    image_width: int = 320
    #: depth readings beyond this are dropped from the live cloud (metres)
    max_depth_m: float = 1.5


@dataclass(frozen=True)
class HintLimits:
    """Thresholds of the capture hints (metres, fractions)."""

    #: the capture protocol's working distance (one constant for the hint, Help, the README and the phantom)
    near_m: float = WORKING_DISTANCE_M[0]
    far_m: float = WORKING_DISTANCE_M[1]
    min_valid_depth: float = 0.80
    #: variance of the Laplacian of the grey image at 320 px width below which the frame is called blurred
    min_sharpness: float = 40.0
    min_wound_pixels: int = 150


@dataclass
class Hint:
    key: str
    ok: bool
    text: str


@dataclass
class Hints:
    distance_m: float | None
    valid_depth: float
    sharpness: float
    wound_pixels: int
    items: list[Hint] = field(default_factory=list)

    @property
    def all_ok(self) -> bool:
        return all(h.ok for h in self.items)


def decimate_cloud(
    depth_m: np.ndarray, color: np.ndarray, intrinsics: CameraIntrinsics, budget: int, *, max_depth_m: float = 1.5
) -> tuple[np.ndarray, np.ndarray]:
    """At most ``budget`` points (float32 (N, 3) in the camera frame, metres) and their RGB colours (uint8).

    A regular pixel stride keeps the cloud even; the stride is chosen from the
    count of valid readings so the budget is nearly filled, and a fixed
    subsample trims any excess.  Integer pixel coordinates are pixel centres.
    """
    if depth_m.ndim != 2 or color.shape[:2] != depth_m.shape:
        raise InputError(f"decimate_cloud: expected depth H×W and colour H×W×3, got {depth_m.shape} and {color.shape}")
    if budget <= 0:
        raise InputError(f"decimate_cloud: point budget must be positive, got {budget}")
    valid = (depth_m > 0) & (depth_m < max_depth_m)
    n_valid = int(np.count_nonzero(valid))
    if n_valid == 0:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
    stride = max(1, int(math.ceil(math.sqrt(n_valid / budget))))
    v, u = np.nonzero(valid[::stride, ::stride])
    v, u = v * stride, u * stride
    if len(u) > budget:
        keep = np.linspace(0, len(u) - 1, budget).astype(np.int64)
        v, u = v[keep], u[keep]
    z = depth_m[v, u].astype(np.float64)
    pts = intrinsics.backproject(u, v, z).astype(np.float32)
    return pts, color[v, u]


def resize_width(rgb: np.ndarray, width: int) -> np.ndarray:
    import cv2

    h, w = rgb.shape[:2]
    if w <= width:
        return rgb
    return cv2.resize(rgb, (width, int(round(h * width / w))), interpolation=cv2.INTER_AREA)


def overlay_mask(
    rgb: np.ndarray, mask: np.ndarray | None, *, color=(0, 200, 255), alpha: float = 0.45, outline: bool = True
) -> np.ndarray:
    """The image with the wound mask tinted and outlined (RGB uint8, same size)."""
    import cv2

    if mask is None:
        return rgb
    if mask.shape != rgb.shape[:2]:
        mask = cv2.resize(mask.astype(np.uint8), (rgb.shape[1], rgb.shape[0]), interpolation=cv2.INTER_NEAREST) > 0
    out = rgb.copy()
    tint = np.array(color, np.float32)
    out[mask] = (out[mask].astype(np.float32) * (1 - alpha) + tint * alpha).astype(np.uint8)
    if outline:
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, tuple(int(c) for c in color), max(1, rgb.shape[1] // 300))
    return out


def sharpness(rgb: np.ndarray) -> float:
    """:func:`~woundview.keyframes.laplacian_variance` at 320 px width (low = motion blur or out of focus)."""
    return laplacian_variance(resize_width(rgb, 320))


def capture_hints(
    depth_m: np.ndarray, rgb: np.ndarray, mask: np.ndarray | None, limits: HintLimits = HintLimits()
) -> Hints:
    """Distance to the wound, valid depth, blur and wound-in-view, each with a short instruction."""
    h, w = depth_m.shape
    if mask is not None and mask.shape != (h, w):
        import cv2

        mask = cv2.resize(mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
    centre = np.zeros((h, w), bool)
    centre[h // 4 : 3 * h // 4, w // 4 : 3 * w // 4] = True
    wound_px = int(np.count_nonzero(mask)) if mask is not None else 0
    region = mask if wound_px >= limits.min_wound_pixels else centre
    d = depth_m[region]
    valid = float(np.count_nonzero(d > 0)) / max(1, d.size)
    dist = float(np.median(d[d > 0])) if np.any(d > 0) else None
    sharp = sharpness(rgb)
    items = []
    if dist is None:
        items.append(Hint("distance", False, "No depth: point the camera at the wound"))
    elif dist < limits.near_m:
        items.append(
            Hint(
                "distance",
                False,
                f"{dist * 100:.0f} cm — move back (aim for {limits.near_m * 100:.0f}–{limits.far_m * 100:.0f} cm)",
            )
        )
    elif dist > limits.far_m:
        items.append(
            Hint(
                "distance",
                False,
                f"{dist * 100:.0f} cm — move closer (aim for {limits.near_m * 100:.0f}–{limits.far_m * 100:.0f} cm)",
            )
        )
    else:
        items.append(Hint("distance", True, f"{dist * 100:.0f} cm — good distance"))
    items.append(
        Hint(
            "depth",
            valid >= limits.min_valid_depth,
            f"Depth {valid * 100:.0f} % valid"
            + ("" if valid >= limits.min_valid_depth else " — avoid glare, check the lens"),
        )
    )
    items.append(
        Hint(
            "blur",
            sharp >= limits.min_sharpness,
            "Sharp" if sharp >= limits.min_sharpness else "Blurred — move more slowly",
        )
    )
    in_view = wound_px >= limits.min_wound_pixels
    touches = bool(
        mask is not None and in_view and (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
    )
    if not in_view:
        items.append(Hint("wound", False, "No wound found — centre it in the view"))
    elif touches:
        items.append(Hint("wound", False, "Wound touches the edge — bring it fully into view"))
    else:
        items.append(Hint("wound", True, "Wound in view"))
    return Hints(dist, valid, sharp, wound_px, items)


class LiveFeed:
    """Runs the source in a thread (frames → ``controller``, an :class:`~woundview.ui.controller.AppController`)
    and the overlay at its own slower rate."""

    def __init__(self, source: Any, controller: Any) -> None:
        self.source = source
        self.c = controller
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._frames, name="woundview-feed", daemon=True),
            threading.Thread(target=self._overlay, name="woundview-overlay", daemon=True),
        ]
        self.error: str | None = None

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        self._stop.set()

    def _frames(self) -> None:
        from ..errors import WoundviewError

        try:
            for frame in self.source:
                if self._stop.is_set():
                    break
                self.c.on_frame(frame)
        except WoundviewError as exc:
            self.error = str(exc)
            log.error("the camera stopped: %s", exc)
            self.c.source_failed(str(exc))
        except Exception as exc:
            log.exception("the frame source failed")
            self.error = str(exc)
            self.c.source_failed(f"{type(exc).__name__}: {exc}")

    def _overlay(self) -> None:
        period = 1.0 / self.c.live_config.image_hz
        while not self._stop.is_set():
            t0 = time.monotonic()
            if self.c.stage in ("live", "waiting", "capturing"):
                try:
                    self.c.refresh_overlay()
                except Exception:
                    log.exception("overlay failed")
            self._stop.wait(max(0.05, period - (time.monotonic() - t0)))
