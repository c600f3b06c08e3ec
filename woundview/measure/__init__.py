"""Wound-bed measurements on a labelled mesh: the reference method's and the clinical ones.

All in metres inside; mm / mm² / mm³ only in the returned :class:`~woundview.types.Measurements`.  The
modules, in the order a measurement runs through them:

* :mod:`.config` — :class:`MeasurementConfig` and the head-to-toe direction;
* :mod:`.topology`, :mod:`.boundary` — the wound bed (connected wound faces, small holes filled) and its outer
  boundary loop;
* :mod:`.curve` — the boundary resampled, Savitzky–Golay smoothed and splined (the perimeter);
* :mod:`.skin_cap` — the skin surface over the wound, from the skin ring around it (the depths, the volume);
* :mod:`.box` — the minimum-volume box;
* :mod:`.geometry` — every number of one labelling (:func:`measure_geometry`);
* :mod:`.corrections`, :mod:`.uncertainty` — a reconstructed surface's known biases, and the 1σ terms;
* :mod:`.quality` — the quality rules, a table evaluated in order;
* :mod:`.wound` — :func:`measure_wound`, which runs them all.

Uncertainty and quality: see :func:`measure_wound` and ``docs/measurements.md``.
"""

from .boundary import BedSelection, Boundary, boundary_loop, measure_boundary, select_bed
from .box import box_extents, box_points, points_inside
from .config import HEAD_DIRECTIONS, HeadDirection, MeasurementConfig, parse_head_direction
from .corrections import box_extent_correction, max_depth_size_bias, perimeter_correction, rim_area_correction
from .curve import periodic_spline, resample_closed, savgol_coefficients, savgol_wrap, smooth_boundary, spline_length
from .geometry import Geometry, measure_geometry, robust_max_depth
from .quality import (
    BED_INSIDE_KEYS,
    CAP_KEYS,
    CLINICAL_EXTENT_KEYS,
    DEPTH_KEYS,
    QUALITY_RULES,
    STEEP_WALL_KEYS,
    STRICT_KEYS,
    QualityRule,
    number_tolerance,
)
from .skin_cap import SkinCap, fit_skin_cap
from .topology import MeshTopology
from .uncertainty import (
    SDC_FACTOR,
    depth_detection_limit,
    hidden_relief_sigma,
    jackknife_sigma,
    max_depth_sigma,
    model_error_sigma,
    propagated_uncertainty,
)
from .wound import MeasureOutcome, measure_wound

__all__ = [
    "BED_INSIDE_KEYS",
    "CAP_KEYS",
    "CLINICAL_EXTENT_KEYS",
    "DEPTH_KEYS",
    "HEAD_DIRECTIONS",
    "QUALITY_RULES",
    "SDC_FACTOR",
    "STEEP_WALL_KEYS",
    "STRICT_KEYS",
    "BedSelection",
    "Boundary",
    "Geometry",
    "HeadDirection",
    "MeasureOutcome",
    "MeasurementConfig",
    "MeshTopology",
    "QualityRule",
    "SkinCap",
    "boundary_loop",
    "box_extent_correction",
    "box_extents",
    "box_points",
    "depth_detection_limit",
    "fit_skin_cap",
    "hidden_relief_sigma",
    "jackknife_sigma",
    "max_depth_sigma",
    "max_depth_size_bias",
    "measure_boundary",
    "measure_geometry",
    "measure_wound",
    "model_error_sigma",
    "number_tolerance",
    "parse_head_direction",
    "perimeter_correction",
    "periodic_spline",
    "points_inside",
    "propagated_uncertainty",
    "resample_closed",
    "rim_area_correction",
    "robust_max_depth",
    "savgol_coefficients",
    "savgol_wrap",
    "select_bed",
    "smooth_boundary",
    "spline_length",
]
