"""The segmentation model's edge uncertainty, as 1σ terms of the outline numbers.

A model mask's edge lies where the wound probability crosses the model's threshold; where the
probability ramps slowly across the edge (a blurred, sloughy or dark rim), the edge could as well
lie a few pixels further in or out.  :func:`edge_statistics` reads that from one mask and its
probability map: the mean width ``w`` (pixels) of the band around the edge where the probability lies
between ``EDGE_LOW`` and ``EDGE_HIGH`` (band pixels near the wound / the mask's perimeter).

:func:`outline_sigma` turns it into a 1σ mean offset of the whole outline.  For a linear ramp the
band 0.25 < p < 0.75 is half of the ramp from 0 to 1, so the ramp spans 2w; the true edge lies
anywhere in it (a uniform distribution: σ = 2w/√12), and the mask is cut on a pixel grid (σ = 1/√12
pixel), so

    σ_edge = k · √((2w)² + 1²) / √12  pixels  (k: the number's scale, below),

carried to millimetres by the wound's equivalent radius (σ_edge / R_px · R_mm: no camera model
needed).  The scale is 1 for a model whose ramp is centred on the true edge.  It is the model's own
calibration, one per number (how far each number strays, in units of the ramp: a thin tip lost moves
the length more than a uniform offset would, while the area's offsets partly cancel): the model
description's ``edge_sigma_scale`` (``{"area_mm2": 0.7, …}``, fitted on the phantom family's tuning seeds,
docs/segmentation.md §16), carried in each keyframe's edge statistics as ``scale``; a model without
one gets ``EDGE_RAMP_SCALE`` for every number (fitted for model 1.1, docs/segmentation.md §9).
A uniform offset δ of the whole outline (all of it moves together: the same model on similar views
errs the same way) gives area P·δ, perimeter 2π·δ
(any simple closed outline), length, width and the box's length and width 2·δ, volume P·δ·mean depth.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "edge_statistics",
    "median_edge",
    "outline_sigma",
    "edge_offset_px",
    "edge_scales",
    "EDGE_RAMP_SCALE",
    "OUTLINE_KEYS",
]

#: the band of probabilities around the threshold counted as "unsure"
EDGE_LOW = 0.25
EDGE_HIGH = 0.75
#: the model's edge error in units of its own ramp's uniform σ, for a model whose description has no
#: ``edge_sigma_scale`` (fitted for model 1.1 on the tuning seeds, docs/segmentation.md §9)
EDGE_RAMP_SCALE = 1.5
#: the numbers the edge's offset moves (their 1σ terms, :func:`outline_sigma`)
OUTLINE_KEYS = ("area_mm2", "perimeter_mm", "length_mm", "width_mm", "box_length_mm", "box_width_mm", "volume_mm3")


def edge_scales(value, where: str = "the model description") -> dict[str, float] | None:
    """The description's ``edge_sigma_scale`` → ``{number: scale}`` (None where absent); a bad one is named.

    A number (one scale for every number) or an object of :data:`OUTLINE_KEYS`, each a positive number;
    a number the object leaves out gets :data:`EDGE_RAMP_SCALE`.
    """
    if value is None:
        return None
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if not _positive(value):
            raise ValueError(f"{where}: 'edge_sigma_scale' must be a positive number, got {value!r}")
        value = {k: float(value) for k in OUTLINE_KEYS}
    if not isinstance(value, dict):
        raise ValueError(
            f"{where}: 'edge_sigma_scale' must be a number or an object like {{\"area_mm2\": 0.7}}, got {value!r}"
        )
    unknown = sorted(set(value) - set(OUTLINE_KEYS) - {"note"})
    if unknown:
        raise ValueError(f"{where}: 'edge_sigma_scale' has unknown key(s) {unknown} (known: {list(OUTLINE_KEYS)})")
    out = {}
    for k in OUTLINE_KEYS:
        v = value.get(k, EDGE_RAMP_SCALE)
        if not _positive(v):
            raise ValueError(f"{where}: 'edge_sigma_scale' {k} must be a positive number, got {v!r}")
        out[k] = float(v)
    return out


def _positive(v) -> bool:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(float(v)) and float(v) > 0
    except OverflowError:  # an integer too large for a float
        return False


def edge_statistics(
    mask: np.ndarray,
    probability: np.ndarray | None,
    *,
    threshold: float | None = None,
    scale: dict[str, float] | None = None,
) -> dict | None:
    """The edge band of one model mask → ``{"band_px", "perimeter_px", "radius_px", "relative_band"}``,
    or None without a probability map or a wound.

    ``band_px``: the mean width of the unsure band (pixels within a quarter of the equivalent diameter
    of the mask with ``EDGE_LOW`` < p < max(``EDGE_HIGH``, threshold)), i.e. their count / the perimeter.
    ``scale`` (the model's :func:`edge_scales`) is kept as the statistics' ``scale``.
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
    out = {
        "band_px": round(band_px, 4),
        "perimeter_px": round(perim, 2),
        "radius_px": round(radius, 3),
        "relative_band": round(band_px / radius, 6),
    }
    if scale:
        out["scale"] = dict(scale)
    return out


def median_edge(stats: dict) -> dict | None:
    """The keyframe with the median relative band of ``{keyframe: edge_statistics or None}`` (its stats)."""
    vals = [s for s in stats.values() if s]
    if not vals:
        return None
    vals.sort(key=lambda s: s["relative_band"])
    return vals[len(vals) // 2]


def edge_offset_px(edge: dict, key: str | None = None) -> float:
    """1σ of the outline's mean offset (pixels) as it moves ``key`` (the edge's ``scale`` for that number;
    :data:`EDGE_RAMP_SCALE` without one) from one keyframe's :func:`edge_statistics` (see the module)."""
    w = max(float(edge["band_px"]), 0.0)
    scale = (edge.get("scale") or {}).get(key, EDGE_RAMP_SCALE) if key is not None else EDGE_RAMP_SCALE
    return scale * math.sqrt((2.0 * w) ** 2 + 1.0) / math.sqrt(12.0)


def outline_sigma(values_mm: dict, edge: dict | None) -> dict[str, float]:
    """1σ terms (mm, mm², mm³) of the outline numbers from the model's edge band (see the module)."""
    if not edge:
        return {}
    A = max(float(values_mm.get("area_mm2") or 0.0), 0.0)
    P = float(values_mm.get("perimeter_mm") or 0.0)
    r_px = float(edge.get("radius_px") or 0.0)
    if A <= 0 or not math.isfinite(A) or r_px <= 0:
        return {}
    R = math.sqrt(A / math.pi)
    d = {k: edge_offset_px(edge, k) / r_px * R for k in OUTLINE_KEYS}  # mm, as each number's scale has it
    out = {
        "area_mm2": P * d["area_mm2"],
        "perimeter_mm": 2 * math.pi * d["perimeter_mm"],
        "length_mm": 2 * d["length_mm"],
        "width_mm": 2 * d["width_mm"],
        "box_length_mm": 2 * d["box_length_mm"],
        "box_width_mm": 2 * d["box_width_mm"],
    }
    md = values_mm.get("mean_depth_mm")
    if md is not None and math.isfinite(float(md)):
        out["volume_mm3"] = P * d["volume_mm3"] * max(float(md), 0.0)
    return {k: float(v) for k, v in out.items()}
