"""The evidence that a predicted region is a wound (its core probability in both passes, its colour contrast
with the skin around it) and the rule a region must pass to be kept."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import SegmentationError
from ..io import lab
from .masks import Component
from .model import ModelSpec

# ----------------------------------------------------------------------------- evidence of a wound


@dataclass(frozen=True)
class RejectRule:
    """The evidence a predicted region needs to be kept as a wound (see :func:`region_evidence`).

    A region is dropped when the probability that the model *and* its mirrored pass give its core is
    below ``min_both_probability`` (a wound looks like a wound either way round; noise, texture and
    inflamed skin are called wound by one pass, or only half-heartedly), or when it hardly differs in
    colour from the skin around it (CIELAB ΔE of the medians below ``min_contrast``: a wound bed is
    red, yellow or black on skin).  Chosen on FUSeg training images and synthetic negatives
    (docs/segmentation.md, "Session 5").  ``RejectRule(0, 0)`` keeps everything.
    """

    min_both_probability: float = 0.0
    min_contrast: float = 0.0

    def passes(self, ev: dict) -> bool:
        if ev.get("both_probability") is not None and ev["both_probability"] < self.min_both_probability:
            return False
        if ev.get("contrast") is not None and ev["contrast"] < self.min_contrast:
            return False
        return True


def region_evidence(
    rgb: np.ndarray,
    labels: np.ndarray,
    comps: list[Component],
    probability: np.ndarray,
    disagreement: np.ndarray | None,
) -> list[dict]:
    """Per component (``labels`` == k + 1 for ``comps[k]``): how much it looks like a wound.

    ``area_fraction`` of the image; ``mean_probability`` and ``peak_probability`` (95th percentile) of the
    model inside it; ``mirror_disagreement`` the mean |p − p_mirrored| inside it (None without a mirrored
    pass); ``both_probability`` the mean of min(p, p_mirrored) over its core (≥ 2 px inside the edge; without a
    mirrored pass the mean of p there); ``contrast`` the CIELAB ΔE (1976) between the median colour (per RGB channel) inside and that of
    a ring around it (width half the equivalent radius, at least 3 px; other regions excluded).
    """
    import cv2

    H, W = labels.shape
    out = []
    for k, c in enumerate(comps):
        r = max(3, int(round(0.5 * math.sqrt(c.area_px / math.pi))))
        x0, y0 = max(0, c.bbox[0] - r - 1), max(0, c.bbox[1] - r - 1)
        x1, y1 = min(W, c.bbox[2] + r + 1), min(H, c.bbox[3] + r + 1)
        lab_c = labels[y0:y1, x0:x1]
        inside = lab_c == k + 1
        p = probability[y0:y1, x0:x1][inside]
        # within r of the region (a distance transform: a large elliptic dilation costs 10 ms at 640×480)
        ring = (cv2.distanceTransform((~inside).astype(np.uint8), cv2.DIST_L2, 3) <= r) & (lab_c == 0)
        contrast = None
        if ring.sum() >= 8:
            crop_rgb = rgb[y0:y1, x0:x1]
            # the two median colours (per channel), converted: a float conversion of two pixels, not of the crop
            med = np.stack([np.median(crop_rgb[inside], axis=0), np.median(crop_rgb[ring], axis=0)])
            lab_ = lab((med[None] / 255.0).astype(np.float32))[0]
            contrast = float(np.linalg.norm(lab_[0] - lab_[1]))
        # the region's core (≥ 2 px inside its edge, or its inner half where it is thinner): free of the
        # edge's probability ramp, which would make a small wound look unsure
        dist = cv2.distanceTransform(np.pad(inside, 1).astype(np.uint8), cv2.DIST_L2, 3)[1:-1, 1:-1]
        core = dist >= min(2.0, 0.5 * float(dist.max()))
        p_core = probability[y0:y1, x0:x1][core]
        dis = None
        if disagreement is not None:
            d_c = disagreement[y0:y1, x0:x1]
            dis = float(d_c[inside].mean())
            p_core = p_core - 0.5 * d_c[core]  # min(p1, p2) = their mean − |p1 − p2| / 2
        both = float(p_core.mean())
        out.append(
            {
                "area_fraction": round(c.area_px / (H * W), 6),
                "mean_probability": round(float(p.mean()), 4),
                "peak_probability": round(float(np.percentile(p, 95)), 4),
                "mirror_disagreement": None if dis is None else round(dis, 4),
                "both_probability": round(both, 4),
                "contrast": None if contrast is None else round(contrast, 2),
                "centroid": [round(c.centroid[0], 1), round(c.centroid[1], 1)],
            }
        )
    return out


DEFAULT_REJECT = RejectRule(min_both_probability=0.85, min_contrast=4.0)


def _count_regions(region: np.ndarray) -> int:
    import cv2

    return int(cv2.connectedComponents(region.astype(np.uint8))[0] - 1)


def _reject_from_spec(spec: ModelSpec, where: Any) -> RejectRule:
    """The description's ``evidence`` key (``{"min_both_probability": p, "min_contrast": dE}``, each optional;
    the cuts depend on how the model's probabilities are calibrated), else :data:`DEFAULT_REJECT`."""
    ev = spec.extra.get("evidence")
    if ev is None:
        return DEFAULT_REJECT
    if not isinstance(ev, dict):
        raise SegmentationError(
            f"{where}: 'evidence' must be an object like {{\"min_both_probability\": 0.85, "
            f'"min_contrast": 4}}, got {ev!r}'
        )
    unknown = set(ev) - {"min_both_probability", "min_contrast", "note"}
    if unknown:
        raise SegmentationError(f"{where}: 'evidence' has unknown key(s) {sorted(unknown)}")
    try:
        bp = float(ev.get("min_both_probability", DEFAULT_REJECT.min_both_probability))
        ct = float(ev.get("min_contrast", DEFAULT_REJECT.min_contrast))
    except (TypeError, ValueError) as exc:
        raise SegmentationError(f"{where}: 'evidence' values must be numbers ({exc})") from exc
    if not (0.0 <= bp <= 1.0) or not (ct >= 0.0 and math.isfinite(ct)):
        raise SegmentationError(
            f"{where}: 'evidence' needs 0 <= min_both_probability <= 1 and min_contrast >= 0, got {bp}, {ct}"
        )
    return RejectRule(bp, ct)
