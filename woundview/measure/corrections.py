"""Corrections of a reconstructed surface's known biases: the rim's lost wall (area), the floor's size bias
(max depth), the box's tips and ripple, the perimeter's tips and ripple, the box depth's bottom."""

from __future__ import annotations

import numpy as np

#: The rim correction of the area (:func:`rim_area_correction`): the surface is a smooth fit, so the first
#: fraction of a millimetre of a wall that falls steeply from the skin is lost — the area read low by up to 20 %
#: on small wounds with steep rims, while the outline itself was placed within 0.07 mm RMS.  The keyframes' raw
#: depth sees that drop (``fusion.rim_steepness``: the median depth below the local skin 0.5-2 mm inside the rim).
#: A wall that meets the skin steeply reaches a large share of the depth there (0.3-0.45 of it on the members
#: that lost 7-20 %), a sloped bowl's wall a small one (0.13-0.28: the surface follows it): the lost area was
#: 0.4 × perimeter × (drop − 0.15 × max depth − 0.1 mm) (the drop reads 0.13-0.38 mm on flat beds: its floor).
RIM_LOSS_FACTOR = 0.4
RIM_DROP_DEPTH_FRACTION = 0.15
RIM_DROP_FLOOR_M = 0.0001
RIM_LOSS_SIGMA_FRACTION = 0.3  # the correction's own 1σ: its residuals on the tuning seeds
#: The max depth's size correction (:func:`max_depth_size_bias`): on the family's 38 members with a depth, the
#: (smoothed) max depth read deeper the larger the bed — all 15 beds over 1500 mm² +0.11 … +0.66 mm, those under
#: 500 mm² scattered about +0.05 mm — as the deepest point of a larger floor is the extreme of more independent surface errors (and the
#: skin cap's level over a larger hole is extrapolated further): b = 0.1 mm · ln(A / 300 mm²) for A > 300 mm².
#: Its own 1σ is half of it, and the volume's 1σ takes the projected area × b (if b is the cap's level, the
#: whole volume moves by that).


MAX_DEPTH_SIZE_BIAS_M = 0.0001
MAX_DEPTH_SIZE_BIAS_AREA_MM2 = 300.0


#: The perimeter's correction (session 8).  The chain's averages cut at one half move a convex edge inwards by
#: ≈ κ s²/2 (the box's tips above), and an inward offset δ shortens a closed curve by ∮ κ δ ds = (s²/2) ∮ κ² ds,
#: dominated by the tips: ≈ π s²/ρ per pair of tips, i.e. ≈ π × the box's tip loss along each extent.  The
#: outline's ripple (≈ 0.1–0.2 mm) lengthens it by a fixed share.  On the family's 210 members 2000–2209 (stored
#: surfaces, ground-truth masks) the perimeter's error (mm) fitted against both gave −2.05 × (the box length's
#: and width's tip losses) + 0.0084 × P (residual SD 1.05 mm, against 1.18 with the tips alone, slope −3.3 ≈ −π;
#: the two regressors are correlated, as small wounds have both the short outline and the sharp tips); fitted on
#: 2000–2119 alone (0.0086, −1.93) it put 81 of the other 90 within 3 % against 74.  Its 1σ is refitted with it
#: (PERIMETER_SIGMA_FRACTION 0.012 → 0.008, the tip's 0.5 mm kept): 2σ then covers 200 of the 210 (95 %).
PERIMETER_TIP_FACTOR = 2.05
PERIMETER_RIPPLE_FRACTION = 0.0084


#: The box's length and width (session 6): each end is an extreme of the outline, and two things move an extreme
#: that do not depend on the box:
#: * the tip's loss.  Each average of the chain (the transfer's vote over its K nearest points, the vote's 1-ring
#:   smoothing, the outline's smoothing window) is cut at one half, and an average cut at one half moves a convex
#:   edge of curvature κ inwards by ≈ κ s²/2 (s the average's scale: the curvature flow of a smoothed indicator).
#:   The tip of an extent E across an extent F has the radius ρ = F²/(2E) of an ellipse's tip, so both ends lose
#:   ≈ s²/ρ = s² · 2E/F² together.  On the 76 tuning members (1000-1015, 2000-2059; stored surfaces, ground-truth
#:   masks) the box length's error against 2E/F² has the slope −1.19 mm² (s ≈ 1.1 mm, the K-NN neighbourhood's
#:   and the smoothing's scale) and the offset +0.30 mm; the residual scatters ±0.4 mm whatever 2E/F².
#: * the outline's ripple: a box takes the outline's extremes, and the ripple the transfer leaves (≈ 0.1-0.2 mm)
#:   reaches out at both ends: round wounds' box lengths and widths read +0.3 mm (the box width's mean +0.33 mm).
#: Both are put back (:func:`box_extent_correction`, reconstructed surfaces with ``box_on_outline``), and their
#: own 1σ (BOX_TIP_SIGMA_FRACTION of the tip's loss, BOX_RIPPLE_SIGMA_MM) enters the box's 1σ, which now holds the
#: box to its tolerance (2σ within 1 mm) like the other numbers.  Replaces a fixed 0.4 mm 1σ that no rule used.
#: The volume's model term (session 6) is the skin cap's level: the volume is the bed's projected area times its
#: mean depth below the cap, so a level off by δ moves it by A·δ.  The level over the hole is extrapolated from the
#: skin ring and is off by about the ring's own residual RMS (the max depth's σ_level): on the 76 tuning members the
#: volume's error over the area (the level it amounts to, RMS 0.15 mm) was within 2 × the ring RMS on 92 %.  It
#: replaces c·P·D² (the wall's area term times the depth: the rounded rim loses a sliver, not a column of the
#: wound's whole depth — deep wounds read their volume within 1.5 % against a 15 % term) and the projected area ×
#: the max depth's size correction (the cap's level counted a second time).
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
    has no length scale but s, and each end loses ≈ s/2 (the two forms meet at ρ = s), so the loss is at most s:
    on the family's thinnest tips (2E/F² > 1 mm⁻¹) the uncapped form over-corrected by +0.2 … +0.6 mm, and on an
    analytic 16 × 4 mm ellipse (ρ = 0.5 mm) by +1 mm.  The ripple's reach (BOX_RIPPLE_OFFSET_MM) is taken off.
    The sum is the correction.
    """
    E, F = max(float(extent_mm), 0.0), max(float(across_mm), 0.0)
    s2 = BOX_TIP_SCALE_MM2
    tip = np.sqrt(s2) if F <= 0 else min(s2 * 2.0 * E / F**2, np.sqrt(s2))
    return float(tip - BOX_RIPPLE_OFFSET_MM), float(tip)


def correct_box_depth(values_mm: dict, deepest_vertex_m: float, depth_bias_mm: float) -> float:
    """Take the deepest vertex's excursion below the smoothed floor, and the max depth's size correction, off the
    box depth in place → what was taken off (mm).

    The box's thickness ends at the bed's deepest *vertex*, the extreme of the surface's noise over the floor
    (+0.15 … +0.7 mm on the family before the max depth was smoothed); the robust max depth measured that
    excursion (deepest vertex − smoothed max depth) and the floor's size bias (:func:`max_depth_size_bias`).
    On the 30 members 2030-2059 the box depth's errors went from +0.1 … +1.6 mm (median +0.46) to within
    ±0.45 mm of the max depth's own error but two (2033 +0.72 on a 12 mm deep bed, 2058 +0.89).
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
