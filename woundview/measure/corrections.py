"""Corrections of a reconstructed surface's known biases: the rim's lost wall (area), the floor's size bias
(max depth), the box's tips and ripple, the perimeter's tips and ripple, the box depth's bottom."""

from __future__ import annotations

import numpy as np

# The fitted constants' measurements: docs/measurements.md, "Measurement parameters and constants".

#: the rim correction (rim_area_correction): the smooth surface loses the first fraction of a millimetre of a
#: wall that falls steeply from the skin; lost area = RIM_LOSS_FACTOR × perimeter × (rim drop −
#: RIM_DROP_DEPTH_FRACTION × max depth − RIM_DROP_FLOOR_M), its own 1σ RIM_LOSS_SIGMA_FRACTION of it
RIM_LOSS_FACTOR = 0.4
RIM_DROP_DEPTH_FRACTION = 0.15
RIM_DROP_FLOOR_M = 0.0001
RIM_LOSS_SIGMA_FRACTION = 0.3
#: the max depth's size bias (max_depth_size_bias): the deepest point of a larger floor is the extreme of more
#: independent surface errors, b = MAX_DEPTH_SIZE_BIAS_M · ln(A / MAX_DEPTH_SIZE_BIAS_AREA_MM2) above that area
MAX_DEPTH_SIZE_BIAS_M = 0.0001
MAX_DEPTH_SIZE_BIAS_AREA_MM2 = 300.0
#: the perimeter's correction (perimeter_correction): the chain's averages cut at one half pull a convex edge in
#: by ≈ κ s²/2, which shortens the outline mostly at its tips (≈ π × the box's tip loss along each extent); the
#: outline's ripple lengthens it by a fixed share
PERIMETER_TIP_FACTOR = 2.05
PERIMETER_RIPPLE_FRACTION = 0.0084
#: the box's length and width (box_extent_correction): both tips of an extent E across F lose ≈ s² · 2E/F² (s the
#: chain's averaging scale, s² = BOX_TIP_SCALE_MM2), and the outline's ripple reaches out at both ends
#: (BOX_RIPPLE_OFFSET_MM)
BOX_TIP_SCALE_MM2 = 1.19
BOX_RIPPLE_OFFSET_MM = 0.3


def rim_area_correction(perimeter_mm: float, max_depth_mm: float, rim_drop_m: float | None) -> tuple[float, float]:
    """(area to add, its 1σ) in mm² for the steep rim wall the surface fit rounds off (see RIM_LOSS_FACTOR).

    ``rim_drop_m``: the raw depth's median drop just inside the rim (``fusion.rim_steepness``).  Without
    it (no raw depth at hand) nothing is added, and the 1σ is that of a drop of half the max depth.
    """
    P, D = max(float(perimeter_mm), 0.0), max(float(max_depth_mm), 0.0) * 1e-3
    if rim_drop_m is None or not np.isfinite(rim_drop_m):
        steep = max(0.0, (0.5 - RIM_DROP_DEPTH_FRACTION) * D - RIM_DROP_FLOOR_M)
        return 0.0, float(RIM_LOSS_FACTOR * P * steep * 1e3)
    steep = max(0.0, float(rim_drop_m) - RIM_DROP_DEPTH_FRACTION * D - RIM_DROP_FLOOR_M)
    corr = float(RIM_LOSS_FACTOR * P * steep * 1e3)
    return corr, RIM_LOSS_SIGMA_FRACTION * corr


def max_depth_size_bias(area_mm2: float) -> float:
    """The max depth's size bias (mm) of a bed of this area (see MAX_DEPTH_SIZE_BIAS_M); 0 up to 300 mm²."""
    a = max(float(area_mm2), 0.0)
    if a <= MAX_DEPTH_SIZE_BIAS_AREA_MM2:
        return 0.0
    return float(MAX_DEPTH_SIZE_BIAS_M * 1e3 * np.log(a / MAX_DEPTH_SIZE_BIAS_AREA_MM2))


def box_extent_correction(extent_mm: float, across_mm: float) -> tuple[float, float]:
    """(to add, the tips' loss) in mm for a box extent ``extent_mm`` across ``across_mm`` (see BOX_TIP_SCALE_MM2).

    The loss of both tips, s²/ρ = s² · 2E/F², holds for a tip blunter than the averages (ρ ≥ s); a sharper one
    has no length scale but s, and each end loses ≈ s/2 (the two forms meet at ρ = s), so the loss is at most s
    (uncapped, the thinnest tips are over-corrected).  The ripple's reach (BOX_RIPPLE_OFFSET_MM) is taken off.
    The sum is the correction.
    """
    E, F = max(float(extent_mm), 0.0), max(float(across_mm), 0.0)
    s2 = BOX_TIP_SCALE_MM2
    tip = np.sqrt(s2) if F <= 0 else min(s2 * 2.0 * E / F**2, np.sqrt(s2))
    return float(tip - BOX_RIPPLE_OFFSET_MM), float(tip)


def correct_box_depth(values_mm: dict, deepest_vertex_m: float, depth_bias_mm: float) -> float:
    """Take the deepest vertex's excursion below the smoothed floor, and the max depth's size correction, off the
    box depth in place → what was taken off (mm).

    The box's thickness ends at the bed's deepest *vertex*, the extreme of the surface's noise over the floor;
    the robust max depth measured that excursion (deepest vertex − smoothed max depth) and the floor's size bias
    (:func:`max_depth_size_bias`).
    """
    smoothed = values_mm["max_depth_mm"] + depth_bias_mm
    off = max(float(deepest_vertex_m) * 1e3 - smoothed, 0.0) + depth_bias_mm
    off = min(off, values_mm["box_depth_mm"])
    values_mm["box_depth_mm"] -= off
    return float(off)


def perimeter_correction(perimeter_mm: float, tip_loss_mm: float) -> float:
    """The perimeter to add (mm) for the outline's ripple and its tips' loss (see PERIMETER_TIP_FACTOR)."""
    return float(
        PERIMETER_TIP_FACTOR * max(float(tip_loss_mm), 0.0) - PERIMETER_RIPPLE_FRACTION * max(float(perimeter_mm), 0.0)
    )


def correct_perimeter(values_mm: dict, box_tips: dict[str, float]) -> None:
    """Add the perimeter's correction to ``values_mm`` in place, from the box's tip losses (both extents)."""
    tip = box_tips["box_length_mm"] + box_tips["box_width_mm"]
    values_mm["perimeter_mm"] = max(
        values_mm["perimeter_mm"] + perimeter_correction(values_mm["perimeter_mm"], tip), 0.0
    )


def correct_box(values_mm: dict) -> dict[str, float]:
    """Add the box length's and width's correction to ``values_mm`` in place → each one's tip loss (mm)."""
    L, W = values_mm["box_length_mm"], values_mm["box_width_mm"]
    (cl, tl), (cw, tw) = box_extent_correction(L, W), box_extent_correction(W, L)
    values_mm["box_length_mm"] = max(L + cl, 0.0)
    values_mm["box_width_mm"] = max(W + cw, 0.0)
    return {"box_length_mm": tl, "box_width_mm": tw}
