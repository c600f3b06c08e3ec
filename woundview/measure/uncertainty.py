"""The 1σ of each number: the propagated noise terms, the surface model's terms, the jackknife over
leave-one-keyframe-out re-measures, and the depth's detection limit (metres inside, mm in the returned dicts)."""

from __future__ import annotations

import numpy as np

from ..types import MEASUREMENT_KEYS
from .config import MeasurementConfig
from .geometry import Geometry

#: the smallest detectable change is 2.77 σ (√2 · 1.96: the difference of two measurements, 95 %)
SDC_FACTOR = 2.77


def propagated_uncertainty(g: Geometry, *, surface_sigma_m: float = 0.0) -> dict[str, float]:
    """1σ terms propagated from the boundary's quantisation and the surface noise (mm units).

    * The boundary is located to about one mesh edge: σ_b = median bed edge / √12 (uniform over one
      edge), correlated over the smoothing window w and independent beyond, so its mean offset over
      the perimeter P is σ_b·√(w/P): area σ = σ_b·√(P·w); perimeter σ = 2π σ_b·√(w/P); each extent
      (two ends, each local) σ = √2 σ_b.
    * The surface: σ_s (the reconstruction's fit residual or registration RMSE) on the deepest
      point and on the box's smallest extent; the cap's level is known to
      σ_cap = cap RMS / √(ring points / 10) (ring residuals correlated over ~10 neighbours).
      max depth σ = √(σ_s² + σ_cap²); mean depth σ = √(σ_cap² + σ_s² / bed vertices);
      volume σ = √((projected area · σ_mean)² + (perimeter · σ_b · mean depth)²).
    """
    sb = g.median_edge_m / np.sqrt(12.0)
    ss = float(surface_sigma_m or 0.0)
    rms = g.cap.residual_rms_m if np.isfinite(g.cap.residual_rms_m) else 0.0
    s_cap = rms / np.sqrt(max(g.cap.ring_points / 10.0, 1.0))
    P = g.boundary.perimeter_m
    w = g.boundary.window * g.boundary.spacing_m
    s_mean = np.sqrt(s_cap**2 + ss**2 / max(len(g.bed_vertices), 1))
    mean_depth = g.values_mm["mean_depth_mm"] / 1e3
    out = {
        "perimeter_mm": 2 * np.pi * sb * np.sqrt(w / P) * 1e3,
        "area_mm2": sb * np.sqrt(P * w) * 1e6,
        "box_length_mm": np.sqrt(2) * sb * 1e3,
        "box_width_mm": np.sqrt(2) * sb * 1e3,
        "box_depth_mm": np.sqrt(2 * ss**2 + sb**2) * 1e3,
        "length_mm": np.sqrt(2) * sb * 1e3,
        "width_mm": np.sqrt(2) * sb * 1e3,
        "max_depth_mm": max_depth_sigma(g) * 1e3,
        "mean_depth_mm": s_mean * 1e3,
        "volume_mm3": np.sqrt((g.projected_area_m2 * s_mean) ** 2 + (sb * np.sqrt(P * w) * mean_depth) ** 2) * 1e9,
    }
    return {k: float(v) for k, v in out.items()}


def max_depth_sigma0(g: Geometry, surface_sigma_m: float) -> float:
    """The deepest vertex's noise at zero depth, √(σ_s² + σ_cap²) (metres): the detection limit's σ₀."""
    rms = g.cap.residual_rms_m if np.isfinite(g.cap.residual_rms_m) else 0.0
    s_cap = rms / np.sqrt(max(g.cap.ring_points / 10.0, 1.0))
    return float(np.sqrt(float(surface_sigma_m or 0.0) ** 2 + s_cap**2))


def max_depth_sigma(g: Geometry) -> float:
    """1σ of the (smoothed) max depth, metres: √(σ_level² + σ_floor²).

    * σ_level, the skin cap's level over the deepest point: the skin ring's residual RMS.  The cap is
      extrapolated across the hole from the ring, so its level there is off by about the ring's own
      roughness, not that over √(ring points): the ring's errors are correlated over its whole width;
    * σ_floor, what the smoothing cannot tell from the floor's shape: the floor's roughness about the
      smoothed depth measured at twice the smoothing radius (``robust_max_depth``), taken at
      MAX_DEPTH_FLOOR_SIGMA_FACTOR of it: on a small curved floor that RMS is partly the floor's own
      curvature, not noise.

    What was measured: docs/measurements.md, "Measurement parameters and constants".
    """
    rms = g.cap.residual_rms_m if np.isfinite(g.cap.residual_rms_m) else 0.0
    return float(np.hypot(rms, MAX_DEPTH_FLOOR_SIGMA_FACTOR * g.floor_roughness_m))


def depth_detection_limit(
    g: Geometry, max_depth_sigma0_m: float, *, config: MeasurementConfig = MeasurementConfig()
) -> dict[str, float]:
    """The smallest maximum depth distinguishable from a flat bed in this capture's surface noise (metres).

    A flat bed does not read 0: its deepest vertex is the largest dip of the reconstructed surface's
    noise over the whole bed.  The limit is the larger of two bounds on that dip, both measured on the
    capture:

    * ``z`` · σ₀ — σ₀ the max depth's own propagated 1σ at zero depth, √(σ_s² + σ_cap²) (σ_s the
      surface-fit residual, see :func:`propagated_uncertainty`): a value within 1.96 σ of zero is not
      significantly non-zero;
    * σ_ring · Φ⁻¹(1 − α / N) — σ_ring the skin ring's residual RMS about the cap (the reconstructed
      surface's own noise where there is no wound), N the bed's vertices, α = 5 %: the level noise alone
      exceeds at one of N independent vertices with probability α (Šidák); the vertices' noise is
      correlated, so fewer are independent and this bound is conservative.

    The ring's bound alone passes a flat bed's correlated dips, hence the first.  Without a surface-fit residual
    (another mesher) σ_s is the registration RMSE and the ring's bound carries the limit.  What was measured:
    docs/measurements.md, "Depth detection limit".
    """
    from scipy.special import ndtri

    n = max(len(g.bed_vertices), 1)
    rms = g.cap.residual_rms_m if np.isfinite(g.cap.residual_rms_m) else 0.0
    ring = rms * float(ndtri(1.0 - config.depth_false_detection / n))
    sig = config.depth_detection_z * max_depth_sigma0_m
    return {"limit_m": max(sig, ring), "sigma_term_m": sig, "ring_term_m": ring}


def jackknife_sigma(full: dict[str, float], subsets: list[dict[str, float]]) -> dict[str, float]:
    """Jackknife standard error from leave-one-out values: √((n−1)/n · Σ (θ_i − θ̄)²)."""
    n = len(subsets)
    out = {}
    for k in MEASUREMENT_KEYS:
        vals = np.array([s[k] for s in subsets if s.get(k) is not None], float)
        if n < 2 or len(vals) < n:
            out[k] = float("nan")
            continue
        out[k] = float(np.sqrt((n - 1) / n * np.sum((vals - vals.mean()) ** 2)))
    return out


# The surface model's 1σ terms (model_error_sigma), fitted on the phantom family with ground-truth masks; what
# was measured: docs/measurements.md, "Measurement parameters and constants".

#: the wall's rounding the rim correction leaves: σ = c · perimeter · max depth, c = WALL_FACTOR_BASE +
#: WALL_FACTOR_SLOPE · max(0, r − 0.5) up to WALL_FACTOR_MAX, r = perimeter · max depth / area ("deep for its size")
WALL_FACTOR_BASE = 0.01
WALL_FACTOR_SLOPE = 0.2
WALL_FACTOR_MAX = 0.15
MAX_DEPTH_FLOOR_SIGMA_FACTOR = 0.6  # the floor roughness's share in the max depth's 1σ (max_depth_sigma)
MAX_DEPTH_SIZE_SIGMA_FRACTION = 0.5  # the max depth's size correction's own 1σ, a share of it
#: the outline's coherent offset against the true edge (its mean over the whole loop) → area σ = this × perimeter
OUTLINE_OFFSET_SIGMA_M = 0.000075
HEAD_ANGLE_SIGMA_RAD = np.deg2rad(1.5)  # the image's up is the head to ±1.5° (hand roll)
PERIMETER_SIGMA_FRACTION = 0.008  # the corrected perimeter's residual share
PERIMETER_SIGMA_FRACTION_UNCORRECTED = 0.012  # the share of a perimeter left uncorrected (no box_on_outline)
PERIMETER_TIP_SIGMA_MM = 0.5  # the outline's tips and short wiggles that the labelled mesh rounds off
#: the box depth from the smoothed floor (correct_box_depth) shares the max depth's error but for the box's own
#: top and tilt: a 1σ term of its own
BOX_DEPTH_OWN_SIGMA_MM = 0.2
BOX_TIP_SIGMA_FRACTION = 0.3  # the box's tip correction's own 1σ, a share of the tip's loss
BOX_RIPPLE_SIGMA_MM = 0.1  # the box's ripple correction's own 1σ
AREA_SIGMA_FRACTION = 0.005
#: the hidden relief: a bed whose depth is below the detection limit L may still be up to L deep, and depth adds
#: surface, ε = ½ D² (1/a² + 1/b²) of an elliptic paraboloid bowl's opening (a, b half the box's length and width;
#: small slopes, so ε is capped at HIDDEN_RELIEF_MAX_EXCESS).  With the depth uniform on [0, L] the shortfall
#: ∝ D² has the 1σ √(1/5 − 1/9) ε(L)·A (the prior's own spread, not fitted)
HIDDEN_RELIEF_SIGMA_FRACTION = float(np.sqrt(1.0 / 5.0 - 1.0 / 9.0))
HIDDEN_RELIEF_MAX_EXCESS = 1.0


def hidden_relief_sigma(values_mm: dict, depth_limit_mm: float) -> float:
    """1σ (mm²) of the area a bed's undetected depth, up to ``depth_limit_mm``, may hide (HIDDEN_RELIEF_*)."""
    a = max(float(values_mm["box_length_mm"]), 1e-6) / 2.0
    b = max(float(values_mm["box_width_mm"]), 1e-6) / 2.0
    L = max(float(depth_limit_mm), 0.0)
    excess = min(0.5 * L * L * (1.0 / a**2 + 1.0 / b**2), HIDDEN_RELIEF_MAX_EXCESS)
    return float(HIDDEN_RELIEF_SIGMA_FRACTION * excess * max(float(values_mm["area_mm2"]), 0.0))


def wall_factor(values_mm: dict) -> float:
    """c of the wall-rounding term (see WALL_FACTOR_*) from the measured perimeter, max depth and area."""
    P, D, A = values_mm["perimeter_mm"], max(values_mm["max_depth_mm"], 0.0), max(values_mm["area_mm2"], 1e-9)
    r = P * D / A
    return float(min(WALL_FACTOR_MAX, WALL_FACTOR_BASE + WALL_FACTOR_SLOPE * max(0.0, r - 0.5)))


def _level_sigma_mm(g: Geometry) -> float:
    """The skin cap's level over the bed, 1σ (mm): the skin ring's residual RMS (0 when there is no ring)."""
    rms = g.cap.residual_rms_m
    return float(rms * 1e3) if np.isfinite(rms) else 0.0


def model_error_sigma(
    g: Geometry,
    *,
    config: MeasurementConfig = MeasurementConfig(),
    rim_sigma_mm2: float = 0.0,
    depth_bias_mm: float = 0.0,
    box_tips: dict[str, float] | None = None,
    hidden_relief_mm2: float = 0.0,
) -> dict[str, float]:
    """1σ terms (mm units) for what the propagated noise does not see: the surface model and the head axis.

    Area: the wall's rounding left after the rim correction (c·P·D), 0.5 % of the area, the outline's
    coherent offset (OUTLINE_OFFSET_SIGMA_M × P), the rim correction's own 1σ (``rim_sigma_mm2``) and the
    surface a depth below the detection limit may hide (``hidden_relief_mm2``, :func:`hidden_relief_sigma`).
    Max depth: half its size correction (``depth_bias_mm``).  Volume: the skin cap's level over the bed, known to
    the skin ring's residual RMS (the max depth's σ_level, :func:`max_depth_sigma`), times the projected area
    (the VOLUME note above).  Box length and width: their corrections' own 1σ (``box_tips``, :func:`box_extent_correction`).
    """
    v = g.values_mm
    P, D = v["perimeter_mm"], max(v["max_depth_mm"], 0.0)
    c = wall_factor(v)
    out = {
        "area_mm2": float(
            np.sqrt(
                (c * P * D) ** 2
                + (AREA_SIGMA_FRACTION * v["area_mm2"]) ** 2
                + (OUTLINE_OFFSET_SIGMA_M * 1e3 * P) ** 2
                + rim_sigma_mm2**2
                + hidden_relief_mm2**2
            )
        ),
        "volume_mm3": float(g.projected_area_m2 * 1e6 * _level_sigma_mm(g)),  # the cap's level (see above)
        "perimeter_mm": float(
            np.hypot(
                (PERIMETER_SIGMA_FRACTION if box_tips is not None else PERIMETER_SIGMA_FRACTION_UNCORRECTED) * P,
                PERIMETER_TIP_SIGMA_MM,
            )
        ),
    }
    if depth_bias_mm > 0:
        out["max_depth_mm"] = MAX_DEPTH_SIZE_SIGMA_FRACTION * depth_bias_mm
    # length and width along a head axis turned by ±δ (the extents of the boundary on the skin plane)
    try:
        q = g.cap.to_local(g.boundary.smoothed_m)[:, :2]
        d = HEAD_ANGLE_SIGMA_RAD
        ext = []
        for a in (-d, d):
            c, s_ = np.cos(a), np.sin(a)
            r = q @ np.array([[c, -s_], [s_, c]])
            ext.append(np.ptp(r, axis=0))
        dl = 0.5 * np.abs(ext[1] - ext[0]) * 1e3
        out["length_mm"], out["width_mm"] = float(dl[0]), float(dl[1])
    except Exception:
        pass
    for k, tip in (box_tips or {}).items():  # the box's corrections' own 1σ (BOX_TIP_SCALE_MM2)
        out[k] = float(np.hypot(BOX_TIP_SIGMA_FRACTION * tip, BOX_RIPPLE_SIGMA_MM))
    return out
