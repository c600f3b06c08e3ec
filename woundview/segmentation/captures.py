"""Segmentation of image files and of a capture's keyframes."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import SegmentationError
from ..io import rgb_from_bgr
from ..progress import ProgressFn
from .segmenter import Segmenter

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def read_rgb_image(path: str | Path) -> np.ndarray:
    """Read a colour image file as RGB uint8 for segmentation; a clear error for a corrupt, grey or odd file."""
    import cv2

    p = Path(path)
    if not p.is_file():
        raise SegmentationError(f"{p}: image file not found")
    data = np.fromfile(str(p), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise SegmentationError(f"{p}: not a readable image (corrupt or not an image file)")
    if img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 1):
        raise SegmentationError(f"{p}: a grey (single-channel) image; the segmenter needs a colour image")
    if img.dtype != np.uint8:
        if img.dtype == np.uint16:
            img = (img >> 8).astype(np.uint8)
        else:
            raise SegmentationError(f"{p}: unsupported pixel type {img.dtype}; expected 8-bit colour")
    if img.shape[2] == 4:
        img = img[..., :3]
    return rgb_from_bgr(img)


# ----------------------------------------------------------------------------- captures


def segment_capture(
    capture,
    frame_indices: Sequence[int] | None = None,
    *,
    segmenter: Segmenter | None = None,
    crop: Any = "auto",
    progress: ProgressFn | None = None,
) -> dict[int, np.ndarray]:
    """Segment frames of a :class:`~woundview.types.Capture` → {frame index: bool H×W mask}.

    Every frame (or those in ``frame_indices``) is run through the model; user-supplied masks
    are *not* consulted here (see :func:`capture_masks`).  An empty mask means "no wound found".
    """
    seg = segmenter if segmenter is not None else Segmenter()
    frames = capture.frames if frame_indices is None else [capture.frame_by_index(int(i)) for i in frame_indices]
    out: dict[int, np.ndarray] = {}
    for n, f in enumerate(frames):
        if progress:
            progress(f"segmenting frame {f.name}", n / max(1, len(frames)))
        out[f.index] = seg.segment(f.color, crop=crop, name=f"frame {f.index} ({f.name})").mask
    if progress:
        progress("segmented", 1.0)
    return out


def capture_masks(
    capture,
    frame_indices: Sequence[int] | None = None,
    *,
    segmenter: Segmenter | None = None,
    crop: Any = "auto",
    progress: ProgressFn | None = None,
) -> tuple[dict[int, np.ndarray], str]:
    """The wound masks the pipeline should use → (masks, origin).

    Masks supplied with the capture (``capture.masks``, a ``masks/`` folder) bypass the model
    everywhere: when the capture has any, those are returned for the asked frames that have
    one (origin ``"supplied"``) and the model is not loaded.  Otherwise the frames are segmented
    (origin ``"model"``).
    """
    wanted = [f.index for f in capture.frames] if frame_indices is None else [int(i) for i in frame_indices]
    if capture.masks:
        return {i: capture.masks[i] for i in wanted if i in capture.masks}, "supplied"
    return segment_capture(capture, wanted, segmenter=segmenter, crop=crop, progress=progress), "model"
