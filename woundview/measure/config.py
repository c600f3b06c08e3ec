"""What the measurements can be told: :class:`MeasurementConfig` and the head-to-toe direction."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import InputError

HEAD_DIRECTIONS = {
    "image-up": (0.0, -1.0, 0.0),
    "image-down": (0.0, 1.0, 0.0),
    "image-left": (-1.0, 0.0, 0.0),
    "image-right": (1.0, 0.0, 0.0),
}


@dataclass(frozen=True)
class MeasurementConfig:
    """Parameters of the measurements (metres).  The measured decisions behind the defaults: docs/measurements.md,
    "Measurement parameters and constants"."""

    hole_fill_fraction: float = 0.05  # holes in the bed smaller than this fraction of its area are filled
    resample_spacing_m: float = 0.00025  # the boundary is resampled at this arc-length step before smoothing
    #: the Savitzky–Golay window as a length along the boundary, at least ``smoothing_edges`` median boundary
    #: edges (it must span the saw-tooth the majority face rule leaves along the edge)
    smoothing_length_m: float = 0.002
    smoothing_edges: float = 10.0
    smoothing_polyorder: int = 2  # 2 keeps a circle's curvature to 4th order
    presmooth_passes: int = 2  # binomial passes, twiced, over the loop's vertices before the resampling (_presmooth)
    extent_twicing: bool = True  # length and width from the twiced Savitzky–Golay curve (S + S(I − S)), not S
    perimeter_on_cap: bool = True  # the perimeter of the boundary's foot points on the skin cap, not through the mesh
    #: the skin ring for the cap starts ``ring_gap_m`` outside the boundary and is ``ring_width_m`` wide (at least
    #: ``ring_width_fraction`` of the wound's equivalent radius)
    ring_gap_m: float = 0.002
    #: the rim check of :func:`~woundview.measure.skin_cap.fit_skin_cap`: the ring moves out by ``rim_band_m`` when
    #: the band just outside the rim sits more than ``rim_offset_limit_m`` off the cap of the skin beyond it
    rim_band_m: float = 0.002
    rim_offset_limit_m: float = 0.00003
    ring_width_m: float = 0.008
    ring_width_fraction: float = 0.3
    #: the highest cap degree tried (lowered when the ring has few points or gaps): degree 2 is fitted, then this
    #: one, kept only where it cuts the ring's residual RMS by ``cap_degree_gain``
    cap_degree: int = 4
    cap_degree_gain: float = 0.5
    similar_bed_ratio: float = 0.5  # a second bed at least this fraction of the first → low confidence
    min_bed_faces: int = 8  # fewer bed faces: no measurement
    cap_residual_limit_m: float = 0.001  # skin ring residual RMS above this → the skin is irregular
    fit_residual_limit_m: float = 0.001  # surface-fit residual above this → every number low confidence
    agreement_limit: float = 0.8  # per-keyframe IoU with the consensus below this → masks disagree
    coverage_limit: float = 0.8  # fraction of bed vertices with depth data nearby
    ring_coverage_limit: float = 0.6  # fraction of angular sectors around the wound with skin points
    steep_wall_deg: float = 60.0  # a bed face tilted more than this from the skin cap counts as steep wall
    steep_wall_limit: float = 0.2  # steep walls over this fraction of the bed's area → low confidence
    depth_detection_z: float = 1.96  # max depth must exceed this many σ of its own noise at zero depth
    depth_false_detection: float = 0.05  # chance that noise alone lifts one of the bed's vertices over the limit
    curvature_quartic: bool = True  # the degree-2 cap carries its curvature's 4th-order term (_quartic_terms)
    box_on_outline: bool = True  # the box of the vertices inside the outline + the outline on the cap (box_points)
    max_depth_smoothing_m: float = 0.001  # the max depth of the depth field smoothed over this (robust_max_depth)
    #: a bed narrower than this (its box width) is too few of the B-spline's 2 mm knot spacings across for its
    #: walls, and so its area, depths and volume, to be resolved
    narrow_bed_m: float = 0.008
    #: the skin cap turning more than this across the wound (a wound wider than a quarter of its limb's
    #: circumference): the length or width along that turn is not vouched for
    max_skin_turn_rad: float = float(np.deg2rad(90.0))
    max_depth_floor_band_m: float = 0.0005  # the floor for its roughness: smoothed depth within this of the max

    def __post_init__(self) -> None:
        if self.smoothing_polyorder < 1:
            raise InputError(f"smoothing_polyorder: expected >= 1, got {self.smoothing_polyorder}")
        if not 0 <= self.cap_degree <= 6:
            raise InputError(f"cap_degree: expected 0..6, got {self.cap_degree}")
        for n in ("resample_spacing_m", "smoothing_length_m", "ring_width_m"):
            if getattr(self, n) <= 0:
                raise InputError(f"{n}: expected > 0, got {getattr(self, n)}")


@dataclass(frozen=True)
class HeadDirection:
    spec: str
    vector_camera: tuple[float, float, float]  # unit vector in the reference camera frame

    def to_dict(self) -> dict:
        return {"spec": self.spec, "vector_camera": [round(v, 6) for v in self.vector_camera]}


def parse_head_direction(spec: str | Sequence[float] | HeadDirection) -> HeadDirection:
    """``image-up|image-down|image-left|image-right|X,Y,Z`` → a unit vector in the reference camera frame.

    image-up is −Y of the reference camera (OpenCV axes: +Y is down in the image).
    """
    if isinstance(spec, HeadDirection):
        return spec
    if isinstance(spec, str):
        s = spec.strip().lower()
        if s in HEAD_DIRECTIONS:
            return HeadDirection(s, HEAD_DIRECTIONS[s])
        try:
            v = np.array([float(p) for p in s.split(",")])
        except ValueError:
            raise InputError(
                f"head direction {spec!r}: expected one of {', '.join(HEAD_DIRECTIONS)} or three numbers X,Y,Z"
            ) from None
        name = spec.strip()
    else:
        v = np.asarray(spec, float).reshape(-1)
        name = ",".join(f"{x:g}" for x in v)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) < 1e-9:
        raise InputError(f"head direction {spec!r}: expected a non-zero vector of three finite numbers X,Y,Z")
    v = v / np.linalg.norm(v)
    return HeadDirection(name, (float(v[0]), float(v[1]), float(v[2])))
