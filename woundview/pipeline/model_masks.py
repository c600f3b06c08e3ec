"""The segmentation model's side of ``measure``: its masks of the keyframes, made when first asked for, and how
sure it is of each mask's edge (the ``edge_band`` rule and the edge σ of :mod:`woundview.seg_uncertainty`)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from ..errors import SegmentationError
from ..seg_uncertainty import edge_scales, edge_statistics
from ..types import MEASUREMENT_KEYS, Capture, Quality

if TYPE_CHECKING:
    from ..segmentation import ModelSpec


class SegmentOutput(Protocol):
    """One image's segmentation, as :class:`woundview.segmentation.SegmentationResult` gives it."""

    mask: np.ndarray  # bool H×W
    probability: np.ndarray | None  # float H×W wound probability (None: a mask-only model)


class WoundSegmenter(Protocol):
    """What :func:`run_measure` needs of a segmenter: :meth:`woundview.segmentation.Segmenter.segment`.

    Its ``spec`` (a :class:`~woundview.segmentation.ModelSpec`: the threshold, the edge σ calibration, the name)
    and ``path`` (the model file) are read where it has them (:func:`_model_spec`, :func:`_model_name`).
    """

    def segment(self, rgb: np.ndarray, *, crop: Any = "auto", name: str = "image") -> SegmentOutput: ...


def _model_spec(segmenter: WoundSegmenter) -> ModelSpec | None:
    """The segmenter's model description (None for one that has none, e.g. a stand-in)."""
    return getattr(segmenter, "spec", None)


def segmentation_confidence(
    mask: np.ndarray,
    probability: np.ndarray | None,
    *,
    low: float = 0.25,
    high: float = 0.75,
    threshold: float | None = None,
) -> dict:
    """How sure the model is of one mask's edge → ``{"edge_band", "mean_probability"}`` (None without
    probabilities or without a wound).

    ``edge_band`` = the pixels near the wound (within a quarter of the mask's equivalent diameter)
    whose wound probability lies between ``low`` and ``high``, as a fraction of the mask's area: how
    much the area would move if the threshold did.  ``MeasureConfig.edge_band_limit`` bounds it (see there;
    the measured tables are docs/measurements.md and docs/segmentation.md).  Masks that agree between
    keyframes can still be consistently wrong; this is the model's own word on each.

    ``threshold``: the model's operating threshold; the band reaches up to it when it is above
    ``high`` — a model cut at 0.8 leaves out every pixel below 0.8, and the area those would add is
    the area's doubt (``--threshold`` here matters most for models cut well above 0.75).
    """
    m = np.asarray(mask, bool)
    area = int(m.sum())
    if probability is None or area == 0:
        return {"edge_band": None, "mean_probability": None}
    import cv2

    p = np.asarray(probability, np.float32)
    if threshold is not None:
        high = max(high, float(threshold))
    r = max(1, int(round(0.25 * 2 * np.sqrt(area / np.pi))))
    near = cv2.dilate(m.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))) > 0
    band = int(np.count_nonzero(near & (p > low) & (p < high)))
    return {"edge_band": round(band / area, 4), "mean_probability": round(float(p[m].mean()), 4)}


class _ModelMasks:
    """The segmentation model's mask of any frame, made when first asked for, with its confidence (per frame)."""

    def __init__(
        self, capture: Capture, model: str | None, crop: str | tuple[float, float], segmenter: WoundSegmenter | None
    ) -> None:
        from .reconstruct import LazyMasks

        self.segmenter = _segmenter(model, segmenter)
        spec = _model_spec(self.segmenter)
        self.threshold = spec.threshold if spec is not None and spec.output == "probability" else None
        # the model's own edge σ calibration (ModelSpec validated it at load)
        try:
            self.edge_scale = edge_scales(
                ((spec.extra if spec is not None else None) or {}).get("edge_sigma_scale"),
                _model_name(self.segmenter) or "the segmentation model",
            )
        except ValueError as exc:  # a description not read through ModelSpec (which refuses it at load)
            raise SegmentationError(str(exc)) from exc
        self.capture, self.crop = capture, crop
        self.confidence: dict[int, dict] = {}
        self.seconds = 0.0
        size = (capture.intrinsics.height, capture.intrinsics.width)
        self.masks = LazyMasks(self._segment, [f.index for f in capture.frames], size)

    def _segment(self, index: int) -> np.ndarray:
        t = time.perf_counter()
        f = self.capture.frame_by_index(index)
        r = self.segmenter.segment(f.color, crop=self.crop, name=f"frame {f.index} ({f.name})")
        mask = np.asarray(r.mask, bool)
        prob = r.probability
        self.confidence[index] = segmentation_confidence(mask, prob, threshold=self.threshold)
        self.confidence[index]["edge"] = edge_statistics(mask, prob, threshold=self.threshold, scale=self.edge_scale)
        self.seconds += time.perf_counter() - t
        return mask

    def model_name(self) -> str | None:
        return _model_name(self.segmenter)


def _segmenter(model: str | None, segmenter: WoundSegmenter | None = None) -> WoundSegmenter:
    if segmenter is None:
        try:
            from ..segmentation import Segmenter
        except ImportError as exc:  # the segmentation module is not installed
            raise SegmentationError(
                "no masks: the capture has no masks/ folder, no --masks was given and the "
                f"segmentation model is unavailable ({exc})"
            ) from exc
        segmenter = Segmenter(model)
    return segmenter


def _model_name(segmenter: WoundSegmenter) -> str | None:
    spec = _model_spec(segmenter)
    model = None if spec is None else f"{spec.name} {spec.version}".strip()
    path: Path | None = getattr(segmenter, "path", None)  # the model file, where the segmenter has one
    if path is not None:
        model = f"{model} ({Path(path).name})" if model else Path(path).name
    return model


#: the numbers the mask's edge decides (all but the deepest point, see :func:`_segmentation_quality`)
EDGE_KEYS = tuple(k for k in MEASUREMENT_KEYS if k != "max_depth_mm")


def _segmentation_quality(q: Quality, conf: dict[int, dict], masks: dict[int, np.ndarray], limit: float) -> None:
    """Downgrade ``q`` when the model is unsure of the wound's edge (see :func:`segmentation_confidence`)."""
    bands = {
        i: c["edge_band"]
        for i, c in conf.items()
        if c.get("edge_band") is not None and masks.get(i) is not None and np.asarray(masks[i]).any()
    }
    if not bands:
        return
    med = float(np.median(list(bands.values())))
    if med > limit:
        worst = max(bands, key=bands.get)
        # every number but the max depth: the outline moves, while the deepest point lies inside the bed and the
        # cap's level moves only a little with the ring (docs/measurements.md)
        q.downgrade(
            "low_confidence",
            f"the segmentation model is unsure of the wound's edge: {100 * med:.0f} % of "
            f"the mask's area has a wound probability between 0.25 and the model's cut (median keyframe; keyframe "
            f"{worst}: {100 * bands[worst]:.0f} %; limit {100 * limit:.0f} %)",
            keys=EDGE_KEYS,
        )
