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
    """Parameters of the measurements (metres).

    hole_fill_fraction: holes in the bed smaller than this fraction of its area are filled.
    resample_spacing_m: the boundary is resampled at this arc-length step before smoothing.
    smoothing_length_m: Savitzky–Golay window as a length along the boundary, at least
        ``smoothing_edges`` median boundary edges: the majority face rule leaves a saw-tooth of
        alternating triangles along the edge (the raw loop reads 60–80 % long); a window of 3 edges
        left +13 %, 8 edges +1.3 %, 12 edges +0.3 %, while a 20 × 6 mm ellipse (tip curvature radius
        1.8 mm) loses 0.1 % at 8 edges and 0.4 % at 12.
    presmooth_passes: binomial passes (twiced, see :func:`_presmooth`) over the loop's vertices before
        the resampling, so that the resampling and the window follow the boundary's true arc length
        rather than the saw-tooth's.  Measured on the five phantom presets (ground-truth masks, the
        same reconstructions): perimeter +2.6 … +7.6 % → +0.2 … +1.7 %; on the 1–2 mm analytic grids
        +0.5 % → −0.2 %; a conforming 20 × 6 mm ellipse unchanged (−0.22 %).
    extent_twicing: the clinical length and width are taken from the boundary smoothed by the
        *twiced* Savitzky–Golay filter (S + S(I − S), the same window) rather than from the perimeter's
        curve: a window of 10 edges is wider than an elongated wound's tip and flattens it (a 15.6 ×
        5.5 mm ellipse, tip radius 0.97 mm, meshed at 0.39 mm: length −0.067 mm; 60 × 21 mm at 1.5 mm:
        −0.21 mm, −0.35 %); twiced −0.032 and −0.097 mm, while on labelled grids (the saw-tooth of the
        face rule) its extents were as close or closer (1 mm jittered grid, 20 × 6 mm ellipse: length
        −0.72 → −0.49 mm).  The perimeter keeps the plain filter (twicing lets more of the ripple
        through, which reads as length).  The unsmoothed, de-staircased loop would be exact on a
        conforming edge but read +0.4 … +1.4 mm on a jittered grid's disk (the extreme of the ripple).
    perimeter_on_cap: measure the perimeter on the boundary's foot points on the skin cap instead of
        through the mesh (on the presets it changed the perimeter by −0.1 … −1.2 %, within the targets
        either way; the reference method measures through the mesh).  On since the surface follows steep
        walls (docs/reconstruction.md): the labelled outline then runs along a wall's top, where the
        mesh is near vertical and the loop's small steps up and down the wall read as length — a 6 mm
        vertical-rim bed +3.6 % through the mesh, +1.1 % on the cap; sd +6.0 % vs −0.3 %.
    smoothing_polyorder: Savitzky–Golay polynomial order (2 keeps a circle's curvature to 4th order).
    ring_gap_m, ring_width_m: the skin ring for the cap starts this far outside the boundary and is
        this wide (at least ``ring_width_fraction`` of the wound's equivalent radius).  8 mm, not 5:
        the cap's level over the bed against the phantoms' true skin read +0.04/+0.14/+0.00/+0.04/−0.05 mm
        at 5 mm (pis4/pis3/sd/heel/flat, with the rim check below) and +0.01/+0.03/−0.09/+0.09/+0.12
        at 8 mm: no better on average (0.07 mm mean |offset| both) but the worst volume error fell from
        +8.5 % (pis3) to +5.1 % (heel); the level scatters by ≈ 0.1 mm with the ring however it is chosen.
    rim_band_m, rim_offset_limit_m: the rim check of :func:`fit_skin_cap` (the ring moves out by
        ``rim_band_m`` when the band just outside the rim sits more than ``rim_offset_limit_m`` off
        the cap of the skin beyond it).
    depth_detection_z, depth_false_detection: the depth's detection limit (see :func:`depth_detection_limit`).
    cap_degree: degree of the polynomial skin cap (lowered when the ring has few points or gaps).
        Degree 2 is fitted, then ``cap_degree`` (4), kept only if it at least halves the ring's
        residual (``cap_degree_gain``): on the pis4 phantom (a 50 mm wound, its skin ring then 2–9 mm wide) degree 4 swung
        the cap by ±1.5 mm across the hole with the ring's gap, degree 2 stayed within 0.4 mm; on a
        strongly curved limb degree 2 leaves the 4th-order term (0.1 mm for a 30 mm wound on an
        80 mm limb).
    """

    hole_fill_fraction: float = 0.05
    resample_spacing_m: float = 0.00025
    smoothing_length_m: float = 0.002
    smoothing_edges: float = 10.0
    smoothing_polyorder: int = 2
    presmooth_passes: int = 2
    extent_twicing: bool = True
    perimeter_on_cap: bool = True
    ring_gap_m: float = 0.002
    rim_band_m: float = 0.002
    rim_offset_limit_m: float = 0.00003
    ring_width_m: float = 0.008
    ring_width_fraction: float = 0.3
    cap_degree: int = 4  # the highest degree tried
    cap_degree_gain: float = 0.5  # a higher degree must halve the ring's residual RMS
    similar_bed_ratio: float = 0.5  # a second bed at least this fraction of the first → low confidence
    min_bed_faces: int = 8
    cap_residual_limit_m: float = 0.001
    fit_residual_limit_m: float = 0.001
    agreement_limit: float = 0.8  # per-keyframe IoU with the consensus below this → masks disagree
    coverage_limit: float = 0.8  # fraction of bed vertices with depth data nearby
    ring_coverage_limit: float = 0.6  # fraction of angular sectors around the wound with skin points
    steep_wall_deg: float = 60.0  # a bed face tilted more than this from the skin cap counts as steep wall
    steep_wall_limit: float = 0.2  # steep walls over this fraction of the bed's area → low confidence
    depth_detection_z: float = 1.96  # max depth must exceed this many σ of its own noise at zero depth
    depth_false_detection: float = 0.05  # chance that noise alone lifts one of the bed's vertices over the limit
    curvature_quartic: bool = True  # the degree-2 cap carries its curvature's 4th-order term (_quartic_terms)
    box_on_outline: bool = True
    max_depth_smoothing_m: float = 0.001  # the max depth of the depth field smoothed over this (robust_max_depth)
    #: a bed narrower than this (its box width) is too few of the B-spline's 2 mm knot spacings across for its
    #: depth to be resolved (session 7: the 11 beds under 8 mm wide of 2000-2119 with a detectable depth read
    #: their max depth −0.97 … +0.60 mm and their volume −70 … +14 % off; the 72 wider within ±0.5 mm but two).
    #: Its area too (session 8): the area is the walls' surface, and the 11 such beds of 2000-2179 read it
    #: −11.7 … +7.8 % (2076's −11.7 % and 2092's −9.6 % `ok`), where the wall term of its 1σ allowed about ±3 %
    narrow_bed_m: float = 0.008
    #: the skin cap turning more than this across the wound (a wound wider than a quarter of its limb's
    #: circumference): the length or width along that turn is not vouched for.  Session 7: the two clinical
    #: widths `ok` outside 1.5 mm on the report sets turned 97° and 109° (a 68 mm wound on a 43 mm limb, a 94 mm
    #: one on a 55 mm limb); on the 120 tuning members the two widths turning over 90° (98°, 101°) were not `ok`
    #: anyway, so the rule costs nothing there (the threshold was set with the report members in view: judged on
    #: a fourth, fresh set, docs/measurements.md)
    max_skin_turn_rad: float = float(np.deg2rad(90.0))
    max_depth_floor_band_m: float = 0.0005  # the floor for its roughness: smoothed depth within this of the max  # the box of the vertices inside the outline + the outline on the cap (box_points)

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
