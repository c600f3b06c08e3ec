"""The segmentation model's edge uncertainty, as 1σ terms of the outline numbers.

A model mask's edge lies where the wound probability crosses the model's threshold; where the
probability ramps slowly across the edge (a blurred, sloughy or dark rim), the edge could as well
lie a few pixels further in or out.  :func:`edge_statistics` reads that from one mask and its
probability map: the mean width (pixels) of the band around the edge where the probability lies
between ``EDGE_LOW`` and ``EDGE_HIGH`` (band pixels near the wound / the mask's perimeter), as a
fraction of the wound's equivalent radius (so that it carries from pixels to metres without a camera
model).  :func:`outline_sigma` turns it into a 1σ mean offset of the whole outline,

    δ = EDGE_SIGMA_SCALE · band width + EDGE_SIGMA_FLOOR  (relative to the equivalent radius),

and propagates a uniform offset of the outline (all of it moves together: the same model on
similar views errs the same way) into each number: area P·δ, perimeter 2π·δ, length, width and
the box's length and width 2·δ, volume P·δ·mean depth.  The constants were fitted on the phantom
family's tuning seeds (docs/segmentation.md); the report seeds are scored with them unchanged.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["edge_statistics", "median_edge", "outline_sigma", "EDGE_SIGMA_SCALE", "EDGE_SIGMA_FLOOR"]

#: the band of probabilities around the threshold counted as "unsure"
EDGE_LOW = 0.25
EDGE_HIGH = 0.75
#: δ (relative to the equivalent radius) per unit relative band width, and its floor (see docs/segmentation.md)
EDGE_SIGMA_SCALE = 0.2
EDGE_SIGMA_FLOOR = 0.0075


def edge_statistics(mask: np.ndarray, probability: np.ndarray | None, *, threshold: float | None = None) -> dict | None:
    """The edge band of one model mask → ``{"band_px", "perimeter_px", "radius_px", "relative_band"}``,
    or None without a probability map or a wound.

    ``band_px``: the mean width of the unsure band (pixels within a quarter of the equivalent diameter
    of the mask with ``EDGE_LOW`` < p < max(``EDGE_HIGH``, threshold)), i.e. their count / the perimeter.
    """
    if probability is None:
        return None
    m = np.asarray(mask, bool)
    area = int(m.sum())
    if area == 0:
        return None
    import cv2

    p = np.asarray(probability, np.float32)
    high = max(EDGE_HIGH, float(threshold)) if threshold is not None else EDGE_HIGH
    radius = math.sqrt(area / math.pi)
    r = max(1, int(round(0.5 * radius)))
    near = cv2.dilate(m.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))) > 0
    band = int(np.count_nonzero(near & (p > EDGE_LOW) & (p < high)))
    contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    perim = float(sum(cv2.arcLength(c, True) for c in contours)) or 2 * math.pi * radius
    band_px = band / perim
    return {"band_px": round(band_px, 4), "perimeter_px": round(perim, 2), "radius_px": round(radius, 3),
            "relative_band": round(band_px / radius, 6)}


def median_edge(stats: dict) -> dict | None:
    """The keyframe with the median relative band of ``{keyframe: edge_statistics or None}`` (its stats)."""
    vals = [s for s in stats.values() if s]
    if not vals:
        return None
    vals.sort(key=lambda s: s["relative_band"])
    return vals[len(vals) // 2]


def outline_sigma(values_mm: dict, edge: dict | None) -> dict[str, float]:
    """1σ terms (mm, mm², mm³) of the outline numbers from the model's edge band (see the module)."""
    if not edge:
        return {}
    A = max(float(values_mm.get("area_mm2") or 0.0), 0.0)
    P = float(values_mm.get("perimeter_mm") or 0.0)
    if A <= 0 or not math.isfinite(A):
        return {}
    R = math.sqrt(A / math.pi)
    d = (EDGE_SIGMA_SCALE * float(edge["relative_band"]) + EDGE_SIGMA_FLOOR) * R  # mm
    out = {"area_mm2": P * d, "perimeter_mm": 2 * math.pi * d, "length_mm": 2 * d, "width_mm": 2 * d,
           "box_length_mm": 2 * d, "box_width_mm": 2 * d}
    md = values_mm.get("mean_depth_mm")
    if md is not None and math.isfinite(float(md)):
        out["volume_mm3"] = P * d * max(float(md), 0.0)
    return {k: float(v) for k, v in out.items()}
