"""Wound-bed measurements on a labelled mesh: the reference method's and the clinical ones.

Pipeline of this module (all in metres inside, mm / mm² / mm³ only in the returned
:class:`~woundview.types.Measurements`):

1. **Wound bed**: connected regions of wound faces (faces sharing an edge); the
   largest by area is the bed (or the one asked for); the others are reported.
   Holes in the bed (non-wound regions enclosed by it) smaller than
   ``hole_fill_fraction`` of its area are filled — they are label noise, not skin
   islands.
2. **Boundary**: the bed's open edges; the loop of the longest component is the
   outer boundary (an Eulerian circuit where a pinch vertex joins two loops, so
   it is always one closed loop).  It is resampled at even arc length, smoothed with
   a Savitzky–Golay filter (``mode="wrap"``, window a physical length), and a closed
   periodic cubic B-spline is interpolated through the smoothed points.
3. **Reference method**: perimeter = the spline's arc length (Gauss–Legendre
   quadrature of |c'(u)| on every knot span); area = the sum of the bed's
   triangle areas; box extents = the minimum-volume box of the bed's vertices
   (``trimesh.bounds.oriented_bounds``' search, see :func:`box_extents`), largest → smallest.
4. **Skin cap**: a robust polynomial height field ``z = f(x, y)`` (degree 2, or 4
   where it halves the ring residual; Tukey-reweighted least squares on a MAD scale)
   over the plane of the boundary, fitted to the mesh vertices in a ring just outside the boundary
   (``ring_gap_m`` … ``ring_gap_m + ring width``).  Depth of a bed vertex = its
   distance to the cap along the cap's normal (closest point on the cap, by
   Gauss–Newton), positive below the skin; mean depth = that depth averaged over the
   bed's surface area; volume = ∫∫ (f − z_bed) dx dy over the bed's projection.
5. **Clinical length / width**: the head-to-toe direction projected onto the
   boundary's plane gives x, the perpendicular on that plane y.  Length = the
   extent of the smoothed boundary along x, measured as arc length along the cap
   on the line y = ȳ through the two extreme points; width likewise along y.

Uncertainty and quality: see :func:`measure_wound` and ``docs/measurements.md``.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .errors import InputError
from .seg_uncertainty import outline_sigma
from .types import MEASUREMENT_KEYS, Measurements, Mesh, Quality, WoundLabels

log = logging.getLogger(__name__)

#: the smallest detectable change is 2.77 σ (√2 · 1.96: the difference of two measurements, 95 %)
SDC_FACTOR = 2.77

# Which numbers each quality rule vouches against (``Quality.downgrade(..., keys=...)``; None = every number).
#: the numbers measured from the skin cap down, or from the bed's thickness: what surface noise alone can fake
DEPTH_KEYS = ("max_depth_mm", "mean_depth_mm", "volume_mm3", "box_depth_mm")
#: the numbers that need the skin cap (depth below it, volume under it); box depth is the bed's own thickness
CAP_KEYS = ("max_depth_mm", "mean_depth_mm", "volume_mm3")
#: the numbers of the bed's inside (a skin hole in the bed changes these; the outer outline's do not)
BED_INSIDE_KEYS = ("area_mm2", "max_depth_mm", "mean_depth_mm", "volume_mm3", "box_depth_mm")
#: the clinical extents along the head-to-toe direction and across it
CLINICAL_EXTENT_KEYS = ("length_mm", "width_mm")
#: the numbers that must never be reported ok when wrong (issue 11): held to 2σ within tolerance
STRICT_KEYS = ("area_mm2", "length_mm", "width_mm", "max_depth_mm")
#: the numbers held to "2σ within tolerance".  The max depth since its σ is its own (max_depth_sigma, the
#: smoothed max depth: family tuning seeds 1000-1015, docs/measurements.md).  The box's length and width since
#: session 6 (their ends' corrections and 1σ, box_extent_correction); not its depth (judged with the max depth).
TOLERANCE_RULE_KEYS = (
    "area_mm2",
    "perimeter_mm",
    "length_mm",
    "width_mm",
    "volume_mm3",
    "max_depth_mm",
    "box_length_mm",
    "box_width_mm",
)
#: of these, the ones held to their whole 1σ (the others to the model terms and a model mask's edge term): the
#: max depth, whose σ is the
#: cap's level and the floor's roughness (max_depth_sigma).  And the perimeter: on the tuning seeds it took the
#: two 45 mm perimeters ok outside 3 % out; a perimeter whose 2σ exceeds 3 % is not vouched for even where it
#: happens to be right (the pipeline tests' synthetic disk: 2σ 3.2 against 2.9 mm)
#: and the box's length and width: their jackknife is most of their spread (a keyframe that moves a tip).
#: And the clinical length and width (session 7), for the same reason: family-2123 (a 94 mm wound wrapped round
#: a 55 mm limb) read its width +1.89 mm `ok` with a jackknife of 0.84 mm that the model terms' rule did not see;
#: on the 120 tuning members the change vouches for 8 fewer right widths and 1 fewer right length, and lets no
#: wrong one through either way
#: And the box depth, where it is taken from the smoothed floor (session 6: then it enters the rule at all)
WHOLE_SIGMA_RULE_KEYS = (
    "max_depth_mm",
    "perimeter_mm",
    "box_length_mm",
    "box_width_mm",
    "length_mm",
    "width_mm",
    "box_depth_mm",
)
#: steep walls: every number but the perimeter (sd, 59 % steep: area −10 %, length −1.6 mm, box width
#: +1.7 mm, max depth +0.9 mm, mean depth +12 % — out of target; its perimeter read +0.2 %)
STEEP_WALL_KEYS = tuple(k for k in MEASUREMENT_KEYS if k != "perimeter_mm")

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


# --------------------------------------------------------------------------- head direction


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


# --------------------------------------------------------------------------- mesh topology


class MeshTopology:
    """Edge and face-adjacency tables of a triangle mesh, built once and reused by every subset."""

    def __init__(self, faces: np.ndarray) -> None:
        F = len(faces)
        e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).astype(np.int64)
        e.sort(axis=1)
        # unique edges through one int64 key per edge: the same sorted order as np.unique(axis=0)
        # (lexicographic), 0.16 s → 0.03 s CPU on the 57k-face pis4 mesh
        n = int(e.max()) + 1 if len(e) else 1
        keys, inv = np.unique(e[:, 0] * n + e[:, 1], return_inverse=True)
        self.edge_vertices = np.stack([keys // n, keys % n], axis=1)
        inv = inv.reshape(-1)
        self.face_edges = inv.reshape(3, F).T  # (F, 3) edge ids
        edge_face = np.tile(np.arange(F), 3)
        order = np.argsort(inv, kind="stable")
        se, sf = inv[order], edge_face[order]
        same = se[1:] == se[:-1]
        self.adjacency = np.stack([sf[:-1][same], sf[1:][same]], axis=1)  # (A, 2) face pairs sharing an edge
        self.edge_count = np.bincount(inv, minlength=len(self.edge_vertices))
        self.n_faces = F

    def components(self, face_mask: np.ndarray) -> tuple[int, np.ndarray]:
        """Connected components (edge-sharing) of the faces in ``face_mask`` → (count, label per face, −1 outside)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        idx = np.flatnonzero(face_mask)
        lab = np.full(self.n_faces, -1)
        if idx.size == 0:
            return 0, lab
        local = np.full(self.n_faces, -1)
        local[idx] = np.arange(idx.size)
        a = local[self.adjacency]
        a = a[(a >= 0).all(axis=1)]
        g = coo_matrix((np.ones(len(a)), (a[:, 0], a[:, 1])), shape=(idx.size, idx.size))
        n, c = connected_components(g, directed=False)
        lab[idx] = c
        return int(n), lab

    def open_edges(self, face_mask: np.ndarray) -> np.ndarray:
        """Edge ids used exactly once by the faces in ``face_mask``."""
        cnt = np.bincount(self.face_edges[face_mask].reshape(-1), minlength=len(self.edge_vertices))
        return np.flatnonzero(cnt == 1)

    @property
    def border_edges(self) -> np.ndarray:
        return np.flatnonzero(self.edge_count == 1)


# --------------------------------------------------------------------------- bed and boundary


@dataclass
class BedSelection:
    faces: np.ndarray  # bool (F,) — the chosen bed, holes filled
    area_m2: float
    others_m2: list[float]  # areas of the other wound regions, largest first
    rank: int  # 0 = the largest
    filled_holes: int
    open_holes: int  # holes left open (too large to be label noise)


def select_bed(
    mesh: Mesh,
    face_labels: np.ndarray,
    *,
    topology: MeshTopology | None = None,
    rank: int = 0,
    face: int | None = None,
    hole_fill_fraction: float = 0.05,
    face_areas: np.ndarray | None = None,
) -> BedSelection | None:
    """Choose the wound bed among the connected wound regions (None when there is no wound face).

    ``rank`` picks the n-th largest region; ``face`` (a face index) picks the region containing it.
    """
    topo = topology or MeshTopology(mesh.faces)
    areas = mesh.face_areas_m2() if face_areas is None else face_areas
    n, lab = topo.components(face_labels)
    if n == 0:
        return None
    comp_area = np.bincount(lab[lab >= 0], weights=areas[lab >= 0], minlength=n)
    order = np.argsort(-comp_area, kind="stable")
    if face is not None:
        if not 0 <= face < mesh.n_faces:
            raise InputError(f"bed face {face}: expected a face index in [0, {mesh.n_faces})")
        if lab[face] < 0:
            raise InputError(f"bed face {face}: that face is not labelled wound")
        chosen = int(lab[face])
    else:
        if not 0 <= rank < n:
            raise InputError(f"bed rank {rank}: there are {n} wound region(s)")
        chosen = int(order[rank])
    bed = lab == chosen
    bed_area = float(comp_area[chosen])
    # Holes: components of the complement that touch neither the mesh border nor another region's outside.
    border_faces = np.zeros(mesh.n_faces, bool)
    be = topo.border_edges
    if be.size:
        border_faces = np.isin(topo.face_edges, be).any(axis=1)
    nc, clab = topo.components(~bed)
    filled = open_holes = 0
    if nc > 1:
        touches = np.bincount(clab[border_faces & (clab >= 0)], minlength=nc) > 0
        carea = np.bincount(clab[clab >= 0], weights=areas[clab >= 0], minlength=nc)
        # the largest complement region is the outside even on a closed mesh
        outside = int(np.argmax(carea))
        for c in range(nc):
            if c == outside or touches[c]:
                continue
            if carea[c] <= hole_fill_fraction * bed_area:
                bed |= clab == c
                filled += 1
            else:
                open_holes += 1
    others = [float(comp_area[c]) for c in order if c != chosen]
    return BedSelection(
        bed, float(areas[bed].sum()), others, int(np.flatnonzero(order == chosen)[0]), filled, open_holes
    )


@dataclass
class Boundary:
    vertex_loop: np.ndarray  # vertex indices of the outer loop, in order (not repeated at the end)
    raw_m: np.ndarray  # (N, 3) the loop's vertex positions
    smoothed_m: np.ndarray  # (M, 3) resampled and Savitzky–Golay smoothed
    spline: Any  # FITPACK tck of the periodic cubic spline, parameter = chord length of the smoothed points
    perimeter_m: float
    raw_length_m: float
    loops: int  # boundary loops of the bed (1 + holes left open)
    touches_mesh_border: bool
    window: int  # Savitzky–Golay window (samples)
    spacing_m: float
    polyorder: int = 2
    extent_spline: Any = None  # the twiced curve's spline, for the clinical length and width

    def sample(self, n: int = 512, *, extent: bool = False) -> np.ndarray:
        """n points of the smoothed boundary's spline (``extent``: of the twiced curve's, see
        ``MeasurementConfig.extent_twicing``)."""
        tck = self.extent_spline if extent and self.extent_spline is not None else self.spline
        t, k = tck[0], tck[2]
        u = np.linspace(t[k], t[-k - 1], n, endpoint=False)
        return spline_eval(tck, u)


def _order_loop(edges: np.ndarray) -> np.ndarray:
    """Vertex order of one closed loop of edges (an Eulerian circuit when a vertex has degree > 2)."""
    verts, inv = np.unique(edges, return_inverse=True)
    inv = inv.reshape(-1, 2)
    deg = np.bincount(inv.reshape(-1), minlength=len(verts))
    if np.all(deg == 2):
        nbr = np.full((len(verts), 2), -1)
        fill = np.zeros(len(verts), int)
        for a, b in inv:
            nbr[a, fill[a]] = b
            fill[a] += 1
            nbr[b, fill[b]] = a
            fill[b] += 1
        order = [0]
        prev, cur = -1, 0
        for _ in range(len(verts) - 1):
            nxt = nbr[cur, 0] if nbr[cur, 0] != prev else nbr[cur, 1]
            prev, cur = cur, nxt
            order.append(cur)
        return verts[np.asarray(order)]
    import networkx as nx

    g = nx.MultiGraph()
    g.add_edges_from(map(tuple, inv))
    if not nx.is_eulerian(g):
        g = nx.eulerize(g)
    circuit = [u for u, _v in nx.eulerian_circuit(g, source=int(inv[0, 0]))]
    return verts[np.asarray(circuit)]


def boundary_loop(
    mesh: Mesh, bed_faces: np.ndarray, *, topology: MeshTopology | None = None
) -> tuple[np.ndarray, int, bool]:
    """The bed's outer boundary as ordered vertex indices → (loop, number of loops, touches the mesh border)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    topo = topology or MeshTopology(mesh.faces)
    eids = topo.open_edges(bed_faces)
    if eids.size < 3:
        raise InputError("wound bed: it has no open boundary (a closed surface)")
    ev = topo.edge_vertices[eids]
    verts, inv = np.unique(ev, return_inverse=True)
    inv = inv.reshape(-1, 2)
    g = coo_matrix((np.ones(len(inv)), (inv[:, 0], inv[:, 1])), shape=(len(verts), len(verts)))
    n, lab = connected_components(g, directed=False)
    elab = lab[inv[:, 0]]
    seg = np.linalg.norm(mesh.vertices_m[ev[:, 0]] - mesh.vertices_m[ev[:, 1]], axis=1)
    length = np.bincount(elab, weights=seg, minlength=n)
    outer = int(np.argmax(length))
    loop = _order_loop(ev[elab == outer])
    touches = bool(np.isin(eids[elab == outer], topo.border_edges).any())
    return loop, int(n), touches


def _closed_arclength(p: np.ndarray) -> np.ndarray:
    seg = np.linalg.norm(np.diff(np.vstack([p, p[:1]]), axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample_closed(
    p: np.ndarray, spacing_m: float, *, min_points: int = 64, max_points: int = 4096
) -> tuple[np.ndarray, float]:
    """Resample a closed polyline at even arc-length steps → (points, actual spacing)."""
    s = _closed_arclength(p)
    L = s[-1]
    n = int(np.clip(np.ceil(L / spacing_m), min_points, max_points))
    u = np.linspace(0.0, L, n, endpoint=False)
    q = np.vstack([p, p[:1]])
    out = np.stack([np.interp(u, s, q[:, i]) for i in range(3)], axis=1)
    return out, L / n


def periodic_spline(points: np.ndarray):
    """A closed periodic cubic B-spline interpolating ``points`` → FITPACK ``tck`` (parameter = chord length).

    ``splprep(per=1, s=0)``: 0.2 ms for 400 points, against 60 ms for ``make_interp_spline(bc_type="periodic")``.
    """
    from scipy.interpolate import splprep

    u = _closed_arclength(points)
    keep = np.concatenate([[True], np.diff(u) > 1e-12])
    q = np.vstack([points, points[:1]])[keep]
    tck, _ = splprep(q.T, u=u[keep], per=1, s=0, k=3)
    return tck


def spline_eval(tck, u: np.ndarray, der: int = 0) -> np.ndarray:
    from scipy.interpolate import splev

    return np.stack(splev(u, tck, der=der), axis=-1)


def spline_length(tck, nodes: int = 5) -> float:
    """Arc length of a B-spline curve: Gauss–Legendre quadrature of |c'(u)| on every knot span."""
    t, k = tck[0], tck[2]
    knots = np.unique(t[k : len(t) - k])
    x, w = np.polynomial.legendre.leggauss(nodes)
    a, b = knots[:-1], knots[1:]
    mid, half = (a + b) / 2, (b - a) / 2
    u = (mid[:, None] + half[:, None] * x[None, :]).reshape(-1)
    speed = np.linalg.norm(spline_eval(tck, u, 1), axis=1).reshape(len(a), nodes)
    return float(np.sum(half * (speed @ w)))


def savgol_coefficients(window: int, polyorder: int) -> np.ndarray:
    """Savitzky–Golay smoothing weights: the centre value of the least-squares polynomial over the window.

    The same numbers as ``scipy.signal.savgol_coeffs(window, polyorder)`` (tested), without importing
    scipy.signal (1 s here, it pulls in scipy.stats).
    """
    half = window // 2
    x = np.arange(-half, half + 1, dtype=float)
    A = np.vander(x, polyorder + 1, increasing=True)
    return np.linalg.pinv(A)[0]


def savgol_wrap(p: np.ndarray, window: int, polyorder: int) -> np.ndarray:
    """Savitzky–Golay smoothing of a closed sequence (rows), wrapping around its ends."""
    c = savgol_coefficients(window, polyorder)
    half = window // 2
    idx = (np.arange(len(p))[:, None] + np.arange(-half, half + 1)[None, :]) % len(p)
    return np.tensordot(p[idx], c, axes=([1], [0]))


def _binomial(p: np.ndarray, passes: int) -> np.ndarray:
    for _ in range(passes):
        p = 0.25 * np.roll(p, 1, axis=0) + 0.5 * p + 0.25 * np.roll(p, -1, axis=0)
    return p


def _presmooth(loop_m: np.ndarray, passes: int) -> np.ndarray:
    """The saw-tooth of the face rule off a closed vertex loop before it is resampled.

    ``passes`` binomial [1, 2, 1] / 4 filters over the loop's vertices (a zero at the alternating,
    vertex-to-vertex frequency of the saw-tooth), "twiced" (Tukey: B(p) + B(p − B(p))) so that a
    smooth curve is kept to 4th order: two plain passes shrank a 15 mm circle meshed at 0.8 mm by
    0.02 mm, twiced < 1 µm.  The resampling that follows is then at even arc length of a curve close
    to the true boundary, not of the saw-tooth (1.6–1.8× longer), so the smoothing window is a true length.
    """
    if passes <= 0 or len(loop_m) < 8:
        return loop_m
    b = _binomial(loop_m, passes)
    return b + _binomial(loop_m - b, passes)


def smooth_boundary(
    raw_m: np.ndarray, *, config: MeasurementConfig = MeasurementConfig()
) -> tuple[np.ndarray, Any, int, float]:
    """Resample, Savitzky–Golay smooth (wrap) and spline a closed boundary → (smoothed, tck, window, spacing)."""
    smoothed, tck, win, spacing, _ = _smooth_boundary(raw_m, config)
    return smoothed, tck, win, spacing


def _smooth_boundary(raw_m: np.ndarray, config: MeasurementConfig):
    """:func:`smooth_boundary` and the twiced curve for the extents → (smoothed, tck, window, spacing, twiced)."""
    edge = np.linalg.norm(np.diff(np.vstack([raw_m, raw_m[:1]]), axis=0), axis=1)
    base = _presmooth(raw_m, config.presmooth_passes)
    p, spacing = resample_closed(base, config.resample_spacing_m)
    length = max(config.smoothing_length_m, config.smoothing_edges * float(np.median(edge)))
    win = int(round(length / spacing)) | 1
    win = max(win, config.smoothing_polyorder + 2 + (config.smoothing_polyorder % 2 == 0))
    if win >= len(p):
        win = len(p) - 1 if (len(p) - 1) % 2 else len(p) - 2
    twiced = p
    if win > config.smoothing_polyorder:
        s = savgol_wrap(p, win, config.smoothing_polyorder)
        if config.extent_twicing:
            # Tukey's twicing, S + S(I − S): the filter's own bias at a tip, S(p) − p, estimated on the
            # smoothed curve and put back — the same window, its bias of one order higher
            twiced = s + savgol_wrap(p - s, win, config.smoothing_polyorder)
        else:
            twiced = s
        p = s
    return p, periodic_spline(p), int(win), float(spacing), twiced


def measure_boundary(
    mesh: Mesh,
    bed_faces: np.ndarray,
    *,
    topology: MeshTopology | None = None,
    config: MeasurementConfig = MeasurementConfig(),
    open_loops: int | None = None,
) -> Boundary:
    loop, n_loops, touches = boundary_loop(mesh, bed_faces, topology=topology)
    raw = mesh.vertices_m[loop]
    smoothed, spl, win, spacing, twiced = _smooth_boundary(raw, config)
    return Boundary(
        loop,
        raw,
        smoothed,
        spl,
        spline_length(spl),
        float(_closed_arclength(raw)[-1]),
        n_loops,
        touches,
        win,
        spacing,
        config.smoothing_polyorder,
        spl if twiced is smoothed else periodic_spline(twiced),
    )


# --------------------------------------------------------------------------- skin cap


def _monomials(degree: int) -> list[tuple[int, int]]:
    return [(i, d - i) for d in range(degree + 1) for i in range(d, -1, -1)]


def _powers(v: np.ndarray, n: int) -> list[np.ndarray]:
    """v⁰ … vⁿ by repeated products (an array's float power is a slow general pow)."""
    out = [np.ones_like(v)]
    for _ in range(n):
        out.append(out[-1] * v)
    return out


@dataclass
class SkinCap:
    """A polynomial height field ``z = f(x, y)`` in a local frame (origin, axes rows x, y, n).

    ``n`` points out of the skin (toward the reference camera).  Coordinates are scaled by
    ``scale_m`` inside the polynomial for conditioning.
    """

    origin_m: np.ndarray
    axes: np.ndarray  # (3, 3) rows: x (head), y, n (outward normal)
    coef: np.ndarray
    degree: int
    scale_m: float
    residual_rms_m: float  # robust RMS of the ring's residuals
    ring_points: int
    ring_coverage: float  # fraction of 24 angular sectors around the wound holding ring points
    ring_gap_m: float = 0.0  # the ring used starts this far outside the boundary
    rim_offset_m: float | None = None  # median of the band just outside the rim off the farther ring's cap
    curvature_quartic: bool = False  # a quadratic plus its curvature's own 4th-order term (see _quartic_terms)

    def to_local(self, p_m: np.ndarray) -> np.ndarray:
        return (np.asarray(p_m) - self.origin_m) @ self.axes.T

    def to_world(self, q: np.ndarray) -> np.ndarray:
        return np.asarray(q) @ self.axes + self.origin_m

    def _design(self, x, y, dx=0, dy=0):
        xs, ys = x / self.scale_m, y / self.scale_m
        px, py = _powers(xs, self.degree), _powers(ys, self.degree)
        cols = []
        for i, j in _monomials(self.degree):
            if i < dx or j < dy:
                cols.append(np.zeros_like(xs))
                continue
            c = 1.0
            for t in range(dx):
                c *= i - t
            for t in range(dy):
                c *= j - t
            cols.append(c * px[i - dx] * py[j - dy] / self.scale_m ** (dx + dy))
        return np.stack(cols, axis=-1)

    def _evaluate(self, x, y, gradient: bool):
        """f (and f_x, f_y) at (x, y) from shared powers: no design matrix (depth_below evaluates the cap
        ~20 times per call over every bed vertex; the matrix and its float powers were 0.3 s of a measure)."""
        xs, ys = np.asarray(x, float) / self.scale_m, np.asarray(y, float) / self.scale_m
        px, py = _powers(xs, self.degree), _powers(ys, self.degree)
        f = np.zeros_like(xs)
        fu, fv = (np.zeros_like(xs), np.zeros_like(xs)) if gradient else (None, None)
        for (i, j), c in zip(_monomials(self.degree), self.coef):
            if c == 0.0:
                continue
            f += c * (px[i] * py[j])
            if gradient and i:
                fu += (c * i) * (px[i - 1] * py[j])
            if gradient and j:
                fv += (c * j) * (px[i] * py[j - 1])
        if gradient:
            fu /= self.scale_m
            fv /= self.scale_m
        return f, fu, fv

    def height(self, x, y):
        return self._evaluate(x, y, False)[0]

    def gradient(self, x, y):
        _, fu, fv = self._evaluate(x, y, True)
        return fu, fv

    def depth_below(self, q: np.ndarray, iterations: int = 6) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance of local points (N, 3) to the cap along its normal (positive below the cap)
        and the foot points on the cap (N, 3), both in local coordinates."""
        x, y, z = q[:, 0].copy(), q[:, 1].copy(), q[:, 2]
        u, v = x.copy(), y.copy()
        for _ in range(iterations):  # Gauss–Newton for the closest point (u, v, f(u, v))
            f, fu, fv = self._evaluate(u, v, True)
            # residual r = (u − x, v − y, f − z), Jacobian columns (1, 0, f_u) and (0, 1, f_v): the normal
            # equations' 2 × 2 matrix [[1 + f_u², f_u f_v], [f_u f_v, 1 + f_v²]] has determinant
            # 1 + f_u² + f_v² ≥ 1, so its closed-form inverse is always safe (and 3× cheaper than a
            # batched solve)
            dz = f - z
            gu, gv = (u - x) + fu * dz, (v - y) + fv * dz  # Jᵀ r
            det = 1.0 + fu * fu + fv * fv
            u = u - ((1.0 + fv * fv) * gu - fu * fv * gv) / det
            v = v - ((1.0 + fu * fu) * gv - fu * fv * gu) / det
        f = self.height(u, v)
        d = np.sqrt((u - x) ** 2 + (v - y) ** 2 + (f - z) ** 2)
        return np.where(self.height(x, y) >= z, d, -d), np.stack([u, v, f], axis=1)


def _plane_frame(points: np.ndarray, head: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(origin, axes rows x, y, n, |head projected|) of the best plane through points, n toward the camera."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[2]
    if np.dot(n, -c) < 0:  # the camera (origin of the reference frame) sees the skin's outer side
        n = -n
    hp = head - np.dot(head, n) * n
    norm = float(np.linalg.norm(hp))
    x = hp / norm if norm > 1e-6 else vt[0]
    y = np.cross(n, x)
    return c, np.stack([x, y, n]), norm


def fit_skin_cap(
    mesh: Mesh,
    bed_faces: np.ndarray,
    boundary_m: np.ndarray,
    head: np.ndarray,
    *,
    config: MeasurementConfig = MeasurementConfig(),
) -> tuple[SkinCap, float]:
    """Fit the skin cap to the ring of mesh vertices just outside the boundary → (cap, |head on plane|).

    The ring is ``ring_gap_m`` … ``ring_gap_m + width`` outside the boundary, unless the skin just
    outside the rim is out of line with the skin beyond it: the cap is first fitted
    ``rim_band_m`` further out, and when the band between (``ring_gap_m`` … ``ring_gap_m +
    rim_band_m``) sits more than ``rim_offset_limit_m`` off that cap (robust median) the farther
    ring is used.  On all five phantom presets the reconstructed surface dips at the rim (rounded
    by the mesher: −0.2 … −1.7 mm within 1 mm) and overshoots by +0.05 … +0.16 mm 2–5 mm out
    (the surface fit ringing across the step), which lifted a cap fitted from 2 mm out by up to
    0.2 mm (mean depth +5…+16 %); a raised (rolled, callused) wound edge is excluded the same way.
    """
    from scipy.spatial import cKDTree

    origin, axes, head_norm = _plane_frame(boundary_m, head)
    q_b = (boundary_m - origin) @ axes.T
    in_bed = np.zeros(mesh.n_vertices, bool)
    in_bed[mesh.faces[bed_faces].reshape(-1)] = True
    poly2 = q_b[:, :2]
    area2 = 0.5 * abs(np.dot(poly2[:, 0], np.roll(poly2[:, 1], -1)) - np.dot(poly2[:, 1], np.roll(poly2[:, 0], -1)))
    r_eq = float(np.sqrt(area2 / np.pi))
    width = max(config.ring_width_m, config.ring_width_fraction * r_eq)
    far_gap = config.ring_gap_m + config.rim_band_m
    reach = far_gap + width
    lo, hi = poly2.min(axis=0) - reach, poly2.max(axis=0) + reach
    q_all = (mesh.vertices_m - origin) @ axes.T
    near = np.flatnonzero(~in_bed & np.all((q_all[:, :2] >= lo) & (q_all[:, :2] <= hi), axis=1))
    q = q_all[near]
    dist, nearest = cKDTree(poly2).query(q[:, :2], distance_upper_bound=reach + 1e-9)
    ok = np.isfinite(dist) & (dist >= config.ring_gap_m)
    q, dist, nearest = q[ok], dist[ok], nearest[ok]
    # outside = on the outer side of the nearest boundary sample (the boundary is dense and smooth)
    tangent = np.roll(poly2, -1, axis=0) - np.roll(poly2, 1, axis=0)
    outward = np.stack([tangent[:, 1], -tangent[:, 0]], 1)
    if area2 > 0 and np.dot(poly2[:, 0], np.roll(poly2[:, 1], -1)) - np.dot(poly2[:, 1], np.roll(poly2[:, 0], -1)) < 0:
        outward = -outward  # clockwise loop
    outside = np.einsum("ij,ij->i", q[:, :2] - poly2[nearest], outward[nearest]) > 0
    q, dist = q[outside], dist[outside]
    scale = max(r_eq + reach, 1e-4)
    centre = q_b[:, :2].mean(axis=0)
    near_ring = q[dist <= config.ring_gap_m + width]
    cap = _fit_cap_ring(near_ring, origin, axes, scale, centre, config)
    cap.ring_gap_m, cap.rim_offset_m = config.ring_gap_m, None
    band = q[dist < far_gap]
    far_ring = q[dist >= far_gap]
    if config.rim_band_m > 0 and len(band) >= 20 and len(far_ring) >= 20:
        far = _fit_cap_ring(far_ring, origin, axes, scale, centre, config)
        if np.isfinite(far.residual_rms_m):
            off = float(np.median(band[:, 2] - far.height(band[:, 0], band[:, 1])))
            cap.rim_offset_m = off
            if abs(off) > config.rim_offset_limit_m and far.ring_coverage >= cap.ring_coverage - 1e-9:
                far.ring_gap_m, far.rim_offset_m = far_gap, off
                cap = far
    return cap, head_norm


def _fit_cap_ring(
    ring: np.ndarray, origin, axes, scale: float, centre: np.ndarray, config: MeasurementConfig
) -> SkinCap:
    """The robust polynomial height field through ring points (local coordinates)."""
    ang = np.arctan2(ring[:, 1] - centre[1], ring[:, 0] - centre[0])
    sectors = np.unique(np.floor((ang + np.pi) / (2 * np.pi) * 24).astype(int) % 24).size if len(ring) else 0
    coverage = sectors / 24.0
    max_degree = config.cap_degree
    if coverage < 0.9:
        max_degree = min(max_degree, 2)
    while max_degree > 0 and len(ring) < 3 * len(_monomials(max_degree)):
        max_degree -= 1
    best = SkinCap(origin, axes, np.zeros(1), 0, scale, np.inf, len(ring), coverage)
    if len(ring) == 0:
        return best
    # degree 2, then 4 only where it explains the ring much better (a strongly curved limb): on noisy
    # skin a higher degree gains little on the ring and swings across the hole (see cap_degree)
    # with config.curvature_quartic the quadratic carries its curvature's 4th-order term, and a free degree 4
    # must halve *its* residual: against the plain quadratic a free quartic won on family seed 1013 (a 68 mm
    # limb) and swung the cap 0.8 mm high over the wound; the curvature's quartic stood 0.27 mm high there
    for degree in sorted({min(2, max_degree), max_degree}):
        cap = _fit_cap_poly(
            ring, origin, axes, scale, coverage, degree, quartic=config.curvature_quartic and degree == 2
        )
        if not np.isfinite(best.residual_rms_m) or cap.residual_rms_m < config.cap_degree_gain * best.residual_rms_m:
            best = cap
    return best


def _fit_cap_poly(
    ring: np.ndarray, origin, axes, scale: float, coverage: float, degree: int, *, quartic: bool
) -> SkinCap:
    """Tukey-reweighted least squares of one polynomial degree (``quartic``: a quadratic plus its curvature's
    4th-order term, refitted together as a fixed point)."""
    cap = SkinCap(origin, axes, np.zeros(len(_monomials(degree))), degree, scale, np.inf, len(ring), coverage)
    A = cap._design(ring[:, 0], ring[:, 1])
    z4 = np.zeros(len(ring))
    w = np.ones(len(ring))
    coef = np.zeros(A.shape[1])
    for _ in range(8):  # Tukey biweight IRLS on a MAD scale
        Aw = A * w[:, None]
        coef = np.linalg.lstsq(Aw.T @ A, Aw.T @ (ring[:, 2] - z4), rcond=None)[0]
        if quartic:
            z4 = _curvature_quartic(coef, scale, ring[:, 0], ring[:, 1])
        r = ring[:, 2] - z4 - A @ coef
        sc = 1.4826 * np.median(np.abs(r - np.median(r))) + 1e-7
        c = 4.685 * sc
        w = np.where(np.abs(r) < c, (1 - (r / c) ** 2) ** 2, 0.0)
    r = ring[:, 2] - z4 - A @ coef
    inl = w > 0
    cap.coef = coef
    if quartic:  # as a degree-4 polynomial: the quadratic plus its curvature's 4th-order term
        cap = SkinCap(
            origin,
            axes,
            _with_curvature_quartic(coef, scale),
            4,
            scale,
            np.inf,
            len(ring),
            coverage,
            curvature_quartic=True,
        )
    cap.residual_rms_m = float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else float("inf")
    return cap


def _quartic_terms(coef2: np.ndarray, scale: float) -> np.ndarray:
    """Coefficients (scaled coordinates, monomials x⁴, x³y, x²y², xy³, y⁴) of the 4th-order term a surface of
    the quadratic's curvature has: (pᵀHp)(pᵀH²p)/8, H the quadratic's Hessian (p = (x, y) from the frame's
    origin).  Exact to 4th order for a cylinder or a sphere (z = −κs²/2 − κ³s⁴/8 along a principal direction
    s, κ = −h), which is what a limb, a heel or a torso is locally."""
    # degree-2 monomials in _monomials order: 1, x, y, x², xy, y² (scaled by ``scale``)
    a20, a11, a02 = coef2[3], coef2[4], coef2[5]
    H = np.array([[2 * a20, a11], [a11, 2 * a02]]) / scale**2
    H2 = H @ H
    A, B, C = H[0, 0], 2 * H[0, 1], H[1, 1]
    D, E, F = H2[0, 0], 2 * H2[0, 1], H2[1, 1]
    return np.array([A * D, A * E + B * D, A * F + B * E + C * D, B * F + C * E, C * F]) / 8.0 * scale**4


def _curvature_quartic(coef2: np.ndarray, scale: float, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    t = _quartic_terms(coef2, scale)
    px, py = _powers(x / scale, 4), _powers(y / scale, 4)
    return t[0] * px[4] + t[1] * px[3] * py[1] + t[2] * px[2] * py[2] + t[3] * px[1] * py[3] + t[4] * py[4]


def _with_curvature_quartic(coef2: np.ndarray, scale: float) -> np.ndarray:
    """The degree-4 coefficient vector (_monomials(4) order) of the quadratic plus its curvature's quartic."""
    out = np.zeros(len(_monomials(4)))
    out[:6] = coef2  # _monomials(4) starts with _monomials(2)'s order: 1, x, y, x², xy, y²
    m4 = _monomials(4)
    for (i, j), t in zip([(4, 0), (3, 1), (2, 2), (1, 3), (0, 4)], _quartic_terms(coef2, scale)):
        out[m4.index((i, j))] = t
    return out


# --------------------------------------------------------------------------- the measurements


@dataclass
class Geometry:
    """Everything measured on one bed, in metres (before the conversion to the reported units)."""

    values_mm: dict[str, float]
    bed: BedSelection
    boundary: Boundary
    cap: SkinCap
    head_on_plane: float  # |head direction projected on the skin plane| (1 = in the plane)
    length_axis_m: np.ndarray  # the head-to-toe direction on the skin plane (reference camera frame)
    bed_vertices: np.ndarray
    min_edge_m: float
    median_edge_m: float
    projected_area_m2: float
    negative_volume_mm3: float
    box_normals: np.ndarray | None = None  # the box search's best face normals (rescored for subsets)
    steep_fraction: float = 0.0  # fraction of the bed's area steeper than config.steep_wall_deg to the skin cap
    deepest_vertex_m: float = 0.0  # the deepest bed vertex below the cap (the max depth before max_depth_smoothing_m)
    floor_roughness_m: float = 0.0  # RMS of the bed's floor about its smoothed depth (see robust_max_depth)
    skin_turn_rad: tuple[float, float] = (0.0, 0.0)  # the cap's turn across the length's and the width's extent


def _min_area_rectangle(p2: np.ndarray) -> tuple[float, float]:
    """Sides of the minimum-area rectangle of 2D points (one side is flush with a hull edge)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        h = p2[ConvexHull(p2).vertices]
    except (QhullError, ValueError):  # collinear
        return float(np.ptp(p2 @ _principal_axis(p2))), 0.0
    e = np.roll(h, -1, axis=0) - h
    d = e / np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-300)
    a = h @ d.T  # (m, edges): coordinate along each edge direction
    b = h @ np.stack([-d[:, 1], d[:, 0]], 1).T
    w, h_ = np.ptp(a, axis=0), np.ptp(b, axis=0)
    i = int(np.argmin(w * h_))
    return float(w[i]), float(h_[i])


def _principal_axis(p: np.ndarray) -> np.ndarray:
    _, _, vt = np.linalg.svd(p - p.mean(axis=0), full_matrices=False)
    return vt[0]


def _box_for_normal(pts: np.ndarray, n: np.ndarray) -> tuple[float, np.ndarray]:
    """(volume, extents) of the smallest box with one face perpendicular to ``n``."""
    n = n / np.linalg.norm(n)
    ref = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(n, ref)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    h = float(np.ptp(pts @ n))
    w, w2 = _min_area_rectangle(pts @ np.stack([u, v], 1))
    return w * w2 * h, np.array([w, w2, h])


def _approx_box_volumes(pts: np.ndarray, normals: np.ndarray, n_angles: int = 45) -> np.ndarray:
    """Box volumes for many face normals at once, the in-plane rotation sampled every 2° (a screen)."""
    ref = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    u = np.cross(normals, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(normals, u)
    th = np.linspace(0, np.pi / 2, n_angles, endpoint=False)
    c, s_ = np.cos(th), np.sin(th)
    out = np.empty(len(normals))
    for i in range(0, len(normals), 64):
        a, b = pts @ u[i : i + 64].T, pts @ v[i : i + 64].T  # (m, B)
        h = np.ptp(pts @ normals[i : i + 64].T, axis=0)
        x = a[:, :, None] * c + b[:, :, None] * s_  # (m, B, K)
        y = -a[:, :, None] * s_ + b[:, :, None] * c
        out[i : i + 64] = (np.ptp(x, axis=0) * np.ptp(y, axis=0)).min(axis=1) * h
    return out


def box_extents(points: np.ndarray) -> np.ndarray:
    """Extents of the minimum-volume bounding box, largest → smallest.

    The search of ``trimesh.bounds.oriented_bounds`` — a box face flush with a convex-hull facet,
    the minimum-area rectangle within that face's plane — on scipy's ``ConvexHull`` (the ``measure``
    command then never imports trimesh, 0.5 s) and coarse to fine: a wound bed is a sheet whose
    every vertex is on the hull (4000 facets for 2000 vertices, 4 s exhaustively), so the facet
    normals (up to sign: n and −n give the same box) are binned at ≈ 4.6° and screened on a
    subsample of ≤ 300 hull points with the in-plane rotation sampled every 2° (vectorised), every
    facet within 5° of the 4 best bins is screened too, and the 10 best are scored exactly (hull
    edges, rotating calipers).  Flat point sets get the minimum-area rectangle in their plane and a
    zero third extent.
    """
    return _box_search(points)[0]


def _box_search(points: np.ndarray, normals: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """(extents largest first, the candidate face normals scored exactly) — see :func:`box_extents`.

    With ``normals`` only those are scored (exactly): the leave-one-keyframe-out beds reuse the full
    bed's 10 best normals (a bed that changes by a few faces keeps its box orientation), which took
    the jackknife's box cost from 4 × 85 ms to 4 × 8 ms CPU on pis4.
    """
    from scipy.spatial import ConvexHull, QhullError

    p = np.asarray(points, float)
    if len(p) < 3:
        return np.array([float(np.ptp(p @ _principal_axis(p))) if len(p) > 1 else 0.0, 0.0, 0.0]), None
    c = p.mean(axis=0)
    _, sv, vt = np.linalg.svd(p - c, full_matrices=False)
    scale = sv[0] if sv.size and sv[0] > 0 else 1.0
    if sv.size >= 3 and sv[2] > 1e-9 * scale:
        try:
            hull = ConvexHull(p)
        except QhullError:
            hull = None
        if hull is not None:
            hp = p[hull.vertices]
            if normals is None:
                normals = hull.equations[:, :3]
                # n and −n give the same box: one sign (the first clearly non-zero component positive)
                flip = np.take_along_axis(normals, np.argmax(np.abs(normals) > 1e-6, axis=1)[:, None], 1) < 0
                normals = np.where(flip, -normals, normals)
                normals = np.unique(np.round(normals, 9), axis=0)
                normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
                normals = np.vstack([normals, vt])  # the principal axes as candidates too
                keys = np.round(normals / 0.08).astype(np.int64)
                _, rep = np.unique(keys, axis=0, return_index=True)
                sub = hp[:: max(1, len(hp) // 300)]
                approx = _approx_box_volumes(sub, normals[rep])
                best = normals[rep[np.argsort(approx, kind="stable")[:4]]]
                close = np.flatnonzero(np.abs(normals @ best.T).max(axis=1) >= np.cos(np.deg2rad(5.0)))
                approx = _approx_box_volumes(sub, normals[close])
                normals = normals[close[np.argsort(approx, kind="stable")[:10]]]
            scored = [_box_for_normal(hp, n) for n in normals]
            i = min(range(len(scored)), key=lambda j: scored[j][0])
            return np.sort(scored[i][1])[::-1], np.asarray(normals)
    q = (p - c) @ vt.T  # flat (or degenerate): rectangle in the principal plane
    w, w2 = _min_area_rectangle(q[:, :2])
    return np.sort(np.array([w, w2, float(np.ptp(q[:, 2])) if q.shape[1] > 2 else 0.0]))[::-1], None


def points_inside(p2: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Which 2D points lie inside the closed polygon ``poly`` (even-odd crossing rule).

    An edge (a, b) is crossed by the horizontal ray from a point at height y exactly when
    min(a_y, b_y) ≤ y < max(a_y, b_y), so with the points sorted by y each edge only looks at the points
    of its own band (a 1024-vertex outline against a bed's thousands of vertices: every edge against
    every point cost 0.2 s CPU per box, five boxes per measure); the crossing's x and the parity are
    the same arithmetic as testing every pair, so the answer is the same, bit for bit.
    """
    p2 = np.asarray(p2, float)
    poly = np.asarray(poly, float)
    inside = np.zeros(len(p2), bool)
    if len(p2) == 0 or len(poly) < 3:
        return inside
    order = np.argsort(p2[:, 1], kind="stable")
    ys = p2[order, 1]
    a, b = poly, np.roll(poly, -1, axis=0)
    lo = np.minimum(a[:, 1], b[:, 1])
    hi = np.maximum(a[:, 1], b[:, 1])
    start = np.searchsorted(ys, lo, side="left")  # first point with y ≥ lo
    stop = np.searchsorted(ys, hi, side="left")  # first point with y ≥ hi
    for i in np.flatnonzero(stop > start):
        idx = order[start[i] : stop[i]]
        ax, ay, bx, by = a[i, 0], a[i, 1], b[i, 0], b[i, 1]
        xi = ax + (p2[idx, 1] - ay) * (bx - ax) / (by - ay)
        inside[idx[p2[idx, 0] < xi]] ^= True
    return inside


def box_points(
    cap: SkinCap, q: np.ndarray, boundary: Boundary, config: MeasurementConfig = MeasurementConfig()
) -> np.ndarray:
    """The points the minimum-volume box is taken of (reference camera frame): the bed's vertices inside its
    outline and the outline itself on the skin cap.

    The bed's faces are the wound faces (≥ 2 of 3 vertices labelled wound), so its vertex set reaches up to
    one mesh edge past the wound's edge all round, and a box is decided by its extreme points: of all
    vertices, the box width read +0.7 mm (family tuning seeds, docs/measurements.md).  The smoothed outline
    (the twiced curve of the clinical length and width) is the wound's edge to a fraction of an edge; laid on
    the skin cap it stands where the ground truth's outline does (skin level) instead of on the rim's
    rounded dip.  ``q``: the bed's vertices in the cap's local frame.
    """
    if not config.box_on_outline or not np.isfinite(cap.residual_rms_m):
        return cap.to_world(q)
    ql = cap.to_local(boundary.sample(1024, extent=True))
    foot = cap.depth_below(ql)[1]
    keep = points_inside(q[:, :2], ql[:, :2])
    return cap.to_world(np.vstack([q[keep], foot]))


def _surface_extent(cap: SkinCap, pts_local: np.ndarray, axis: int) -> tuple[float, float]:
    """(extent of the points along a local axis (0 = x, 1 = y) as arc length along the cap, how far the cap
    turns between its ends (radians): the difference of its slope angles there, in the plane of that axis —
    0 on flat skin; a wound spanning a quarter of a limb's circumference turns 90°)."""
    a = pts_local[:, axis]
    i0, i1 = int(np.argmin(a)), int(np.argmax(a))
    other = 1 - axis
    c = 0.5 * (pts_local[i0, other] + pts_local[i1, other])
    s = np.linspace(a[i0], a[i1], 257)
    if axis == 0:
        g = cap.gradient(s, np.full_like(s, c))[0]
    else:
        g = cap.gradient(np.full_like(s, c), s)[1]
    arc = (
        float(np.trapezoid(np.sqrt(1 + g**2), s)) if hasattr(np, "trapezoid") else float(np.trapz(np.sqrt(1 + g**2), s))
    )
    return arc, float(abs(np.arctan(g[-1]) - np.arctan(g[0])))


def _head_on_skin(h: np.ndarray, boundary_m: np.ndarray, spec: str) -> np.ndarray:
    """The head direction as a direction on the skin plane (reference camera frame).

    ``image-*`` specs name a direction *in the image* ("the top of the image toward the head"): on the
    skin it is the direction that the camera sees along that image axis — the skin plane cut by the plane
    through the camera centre, the wound's centre and ``h`` — not ``h`` projected along the skin's normal.
    The two agree for a view square onto the skin and part when the reference view is oblique: on the
    phantom family (reference views up to 30° off in both directions) the normal projection turned the
    axis by 10–12°, and diagonal wounds read their length and width 10–18 mm off.  An explicit X,Y,Z
    spec is a direction in space and is projected along the normal.
    """
    if not str(spec).startswith("image-") or len(boundary_m) < 3:
        return h
    c = boundary_m.mean(axis=0)
    _, _, vt = np.linalg.svd(boundary_m - c, full_matrices=False)
    n = vt[2]
    d = np.cross(n, np.cross(c, h))
    norm = np.linalg.norm(d)
    if norm < 1e-9:  # looking along the head direction itself: fall back to the projection
        return h
    d /= norm
    return d if np.dot(d, h) >= 0 else -d


def measure_geometry(
    mesh: Mesh,
    face_labels: np.ndarray,
    head: HeadDirection,
    *,
    topology: MeshTopology | None = None,
    config: MeasurementConfig = MeasurementConfig(),
    bed_rank: int = 0,
    bed_face: int | None = None,
    face_areas: np.ndarray | None = None,
    box_normals: np.ndarray | None = None,
) -> Geometry | str:
    """The measurements of one labelling; a string says why there are none.

    ``box_normals``: score the box only with a face normal to these directions (the candidates of an
    earlier full search, see :func:`box_extents`) instead of searching.
    """
    topo = topology or MeshTopology(mesh.faces)
    areas = mesh.face_areas_m2() if face_areas is None else face_areas
    bed = select_bed(
        mesh,
        face_labels,
        topology=topo,
        rank=bed_rank,
        face=bed_face,
        hole_fill_fraction=config.hole_fill_fraction,
        face_areas=areas,
    )
    if bed is None:
        return "no wound faces on the mesh"
    if np.count_nonzero(bed.faces) < config.min_bed_faces:
        return f"the wound bed has only {np.count_nonzero(bed.faces)} face(s) (fewer than {config.min_bed_faces})"
    try:
        boundary = measure_boundary(mesh, bed.faces, topology=topo, config=config)
    except InputError as exc:
        return str(exc)
    h = _head_on_skin(np.asarray(head.vector_camera, float), boundary.smoothed_m, head.spec)
    cap, head_norm = fit_skin_cap(mesh, bed.faces, boundary.smoothed_m, h, config=config)
    bf_mesh = mesh.faces[bed.faces]
    vids, bf = np.unique(bf_mesh, return_inverse=True)  # bf: the bed's faces in bed-vertex numbering
    bf = bf.reshape(-1, 3)
    V = mesh.vertices_m[vids]
    # depth and volume (bed vertices only)
    q = cap.to_local(V)
    ext, box_cands = _box_search(box_points(cap, q, boundary, config), box_normals)
    if np.isfinite(cap.residual_rms_m):
        depth_v = cap.depth_below(q)[0]
        hdiff = cap.height(q[:, 0], q[:, 1]) - q[:, 2]
    else:
        depth_v = np.zeros(len(vids))
        hdiff = np.zeros(len(vids))
    tri = q[bf]
    proj = 0.5 * np.abs(
        (tri[:, 1, 0] - tri[:, 0, 0]) * (tri[:, 2, 1] - tri[:, 0, 1])
        - (tri[:, 2, 0] - tri[:, 0, 0]) * (tri[:, 1, 1] - tri[:, 0, 1])
    )
    # mean depth: the depth averaged over the bed's surface area (as the phantom's ground truth);
    # volume / opening area would be larger on a bowl (the bed's area exceeds the opening's)
    bed_area = areas[bed.faces]
    face_depth = depth_v[bf].mean(axis=1)
    mean_depth = float(np.sum(bed_area * face_depth) / max(bed_area.sum(), 1e-300))
    signed_vol = proj * hdiff[bf].mean(axis=1)
    volume = float(signed_vol.sum())
    perimeter = boundary.perimeter_m
    if config.perimeter_on_cap and np.isfinite(cap.residual_rms_m):
        foot = cap.depth_below(cap.to_local(boundary.smoothed_m))[1]
        perimeter = spline_length(periodic_spline(cap.to_world(foot)))
    # clinical length / width along the skin
    pts = cap.to_local(boundary.sample(1024, extent=True))
    (length, turn_l), (width, turn_w) = _surface_extent(cap, pts, 0), _surface_extent(cap, pts, 1)
    turn = (turn_l, turn_w)
    e = np.linalg.norm(V[bf[:, [1, 2, 0]]] - V[bf], axis=2)
    deepest = max(float(depth_v.max()), 0.0)
    max_depth, rough = robust_max_depth(
        q[:, :2], depth_v, bf, bed_area, config.max_depth_smoothing_m, config.max_depth_floor_band_m
    )
    vals = {
        "perimeter_mm": perimeter * 1e3,
        "area_mm2": float(areas[bed.faces].sum()) * 1e6,
        "box_length_mm": float(ext[0]) * 1e3,
        "box_width_mm": float(ext[1]) * 1e3,
        "box_depth_mm": float(ext[2]) * 1e3,
        "length_mm": length * 1e3,
        "width_mm": width * 1e3,
        "max_depth_mm": max(max_depth, 0.0) * 1e3,
        "mean_depth_mm": max(mean_depth, 0.0) * 1e3,
        "volume_mm3": max(volume, 0.0) * 1e9,
    }
    # steep walls: the surface is a height field over the skin plane, which cannot follow walls near
    # vertical and rounds them off.  Measured on the phantoms with ground-truth masks: sd (15 mm deep,
    # 18 mm wide) has 59 % of its bed steeper than 60° and reads area −10 %, max depth +0.9 mm, while
    # pis3/pis4/heel/flat have 0 % and read area within 2 %.
    # a face's area projected on the cap's plane over its area is |cos| of its tilt to the cap's normal
    steep = proj < np.cos(np.deg2rad(config.steep_wall_deg)) * bed_area
    steep_fraction = float(bed_area[steep].sum() / max(bed_area.sum(), 1e-300))
    return Geometry(
        vals,
        bed,
        boundary,
        cap,
        head_norm,
        cap.axes[0].copy(),
        vids,
        float(e.min()),
        float(np.median(e)),
        float(proj.sum()),
        float(-signed_vol[signed_vol < 0].sum()) * 1e9,
        box_cands,
        steep_fraction,
        deepest,
        rough,
        turn,
    )


def robust_max_depth(
    xy: np.ndarray, depth: np.ndarray, faces: np.ndarray, face_area: np.ndarray, radius_m: float, band_m: float
) -> tuple[float, float]:
    """(max depth, floor roughness) of a bed: the deepest point of its depth field smoothed over ``radius_m``.

    The deepest *vertex* is the extreme of the reconstructed surface's error over the whole floor: on the
    family's tuning seeds (docs/measurements.md) it read +0.15 … +0.71 mm too deep, the worst on small,
    rough floors.  Here each vertex's depth is the area-weighted Gaussian mean (σ = ``radius_m``, cut at 2σ)
    of the depths around it on the skin plane (``xy``: the bed's vertices in the cap's frame), computed at
    the vertices within 1 mm of the deepest, and the max depth is the largest of those.  The floor roughness
    is the RMS of the raw depths about the depths smoothed over twice the radius, over the floor (smoothed
    depth within ``band_m`` of the max): the scale of the floor's errors the smoothing cannot tell from its
    shape (the 1σ, see :func:`max_depth_sigma`).  ``radius_m`` 0: the deepest vertex, roughness 0.
    """
    from scipy.spatial import cKDTree

    if radius_m <= 0 or len(depth) < 4:
        return float(depth.max()), 0.0
    va = np.zeros(len(depth))
    np.add.at(va, faces.reshape(-1), np.repeat(face_area / 3.0, 3))
    cand = np.flatnonzero(depth >= depth.max() - max(0.001, band_m))
    tree = cKDTree(xy)
    # every candidate's neighbours at once, each list sorted (a fixed summation order: determinism); one pass
    # over the flattened pairs instead of a loop per candidate (a large flat floor has thousands of them:
    # 2015's 83 mm bed 5 s of its 10 s measurement, loaded)
    nbrs = tree.query_ball_point(xy[cand], 4.0 * radius_m, return_sorted=True)
    lens = np.fromiter((len(nb) for nb in nbrs), dtype=np.int64, count=len(nbrs))
    nb = np.fromiter(itertools.chain.from_iterable(nbrs), dtype=np.int64, count=int(lens.sum()))
    row = np.repeat(np.arange(len(cand)), lens)
    starts = np.concatenate([[0], np.cumsum(lens)[:-1]])  # each candidate is its own neighbour: no empty run
    r2 = np.sum((xy[nb] - xy[cand][row]) ** 2, axis=1) / radius_m**2
    w = np.where(r2 <= 4.0, np.exp(-0.5 * r2), 0.0) * va[nb]
    w2 = np.exp(-0.125 * r2) * va[nb]
    dn = depth[nb]
    sm = np.add.reduceat(w * dn, starts) / np.maximum(np.add.reduceat(w, starts), 1e-300)
    sm2 = np.add.reduceat(w2 * dn, starts) / np.maximum(np.add.reduceat(w2, starts), 1e-300)
    best = float(sm.max())
    floor = sm >= best - band_m
    rough = float(np.sqrt(np.average((depth[cand][floor] - sm2[floor]) ** 2, weights=va[cand][floor] + 1e-300)))
    return best, rough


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
      roughness, not that over √(ring points) (the ring's errors are correlated over its whole width: the
      mesh stands +0.04 … +0.14 mm high 2–6 mm outside the rim on the family's tuning seeds, and the cap's
      level over the bed scattered −0.10 … +0.27 mm, RMS 0.14 mm, against a ring RMS of 0.06–0.25 mm);
    * σ_floor, what the smoothing cannot tell from the floor's shape: the floor's roughness about the
      smoothed depth measured at twice the smoothing radius (``robust_max_depth``): on the tuning seeds
      the floors rougher than 0.15 mm were the small wounds whose deepest vertex read +0.4 … +0.7 mm.
      Taken at 0.6 of it (MAX_DEPTH_FLOOR_SIGMA_FACTOR): on a small curved floor that RMS is partly the
      floor's own curvature, not noise; on the family's 38 members with a depth the smoothed max depth's
      errors stayed within 0.8 of the roughness, and the whole 1σ still covered 95 % of them at 2σ.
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

    Measured (ground-truth masks, 4 keyframes, 40 frames, seed 0): the flat phantom (depth 0) reads a
    max depth of 1.09 mm with σ₀ = 0.77 mm (σ_s 0.77, cap RMS 0.17 mm), so limit = max(1.51, 0.73) =
    1.51 mm; its bed's depths have σ 0.24 mm (the skin ring's 0.17 mm plus the bed's granulation relief),
    correlated over 2–3 mm (the mesher's 2 mm knots), and the 1.09 mm is a 4.2 σ dip — the ring's
    bound alone (0.73 mm) would pass it.  The shallowest real bed of the presets (heel, 3.0 mm) is 2 ×
    the limit.  Without a surface-fit residual (another mesher) σ_s is the registration RMSE (≈ 0.08 mm)
    and the ring's bound carries the limit.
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


@dataclass
class MeasureOutcome:
    """The result of :func:`measure_wound`: the numbers and the geometry they were taken from."""

    measurements: Measurements
    geometry: Geometry | None
    face_labels: np.ndarray  # the labelling measured (before the bed was chosen)
    subsets: list[dict[str, float] | None] = field(default_factory=list)  # leave-one-keyframe-out values

    @property
    def bed_faces(self) -> np.ndarray | None:
        return None if self.geometry is None else self.geometry.bed.faces

    def boundary_json(self) -> dict:
        if self.geometry is None:
            return {"frame": "reference_camera", "units": "m", "closed": True, "points": []}
        b = self.geometry.boundary
        return {
            "frame": "reference_camera",
            "units": "m",
            "closed": True,
            "points": np.round(b.smoothed_m, 7).tolist(),
            "raw_vertex_indices": b.vertex_loop.tolist(),
            "savgol_window": b.window,
            "savgol_polyorder": b.polyorder,
            "spacing_m": b.spacing_m,
            "perimeter_m": b.perimeter_m,
        }


def measure_wound(
    mesh: Mesh,
    labels: WoundLabels | np.ndarray,
    *,
    head_direction: str | Sequence[float] | HeadDirection = "image-up",
    config: MeasurementConfig = MeasurementConfig(),
    transfer=None,
    bed_rank: int = 0,
    bed_face: int | None = None,
    surface_sigma_m: float | None = None,
    fit_residual_m: float | None = None,
    quality: Quality | None = None,
    topology: MeshTopology | None = None,
    reconstructed: bool = False,
    segmentation_edge: dict | None = None,
    on_geometry=None,
    rim_drop_m: float | None = None,
    bspline_surface: bool = False,
) -> MeasureOutcome:
    """Measure the wound bed of a labelled mesh, with a 1σ uncertainty per number and a quality status.

    ``labels`` are :class:`WoundLabels` or a per-face bool array.  With ``transfer`` (a
    :class:`woundview.transfer.TransferResult`) the labels default to its consensus, the uncertainty
    includes the jackknife spread over leave-one-keyframe-out re-transfers, and the masks'
    agreement, border cuts and depth coverage enter the quality.  ``quality`` carries reasons from
    earlier stages (it is copied, then downgraded here).  ``surface_sigma_m`` is the surface noise
    propagated into the depths (default: ``fit_residual_m`` or 0).  ``reconstructed``: the mesh is a
    reconstruction from a capture (the pipeline's), so the 1σ includes the surface model's error terms
    (:func:`model_error_sigma`) and a number is ok only when its spread fits its tolerance.
    ``segmentation_edge``: the model masks' edge band (:func:`woundview.seg_uncertainty.edge_statistics`),
    whose outline offset enters the outline numbers' 1σ (None: given masks, no such term).
    ``on_geometry(g)``: called with the whole bed's :class:`Geometry` as soon as it is measured — its
    ``values_mm`` are the numbers returned — before the jackknife, the 1σ and the quality (the app shows
    outline and area first; ``pipeline.measure.run_measure``'s ``partial``).
    ``rim_drop_m``: the keyframes' raw depth drop just inside the rim (``fusion.rim_steepness``), from
    which a reconstructed surface's area is corrected for the steep rim wall it rounds off
    (:func:`rim_area_correction`; the uncorrected area is kept in ``extra["rim_correction"]``).
    ``bspline_surface``: the surface is the pipeline's B-spline fit, whose errors are correlated over its
    knots (2 mm), so the max depth takes its size correction (:func:`max_depth_size_bias`; calibrated on that
    surface only — white vertex noise averages out under the 1 mm smoothing).
    """
    q = quality.copy() if quality is not None else Quality()
    head = parse_head_direction(head_direction)
    face_labels = labels.face_labels if isinstance(labels, WoundLabels) else np.asarray(labels, bool)
    if face_labels.shape != (mesh.n_faces,):
        raise InputError(f"face labels: expected ({mesh.n_faces},) like the mesh's faces, got {face_labels.shape}")
    topo = topology or MeshTopology(mesh.faces)
    extra: dict[str, Any] = {"head_direction": head.to_dict(), "other_beds": {"count": 0, "areas_mm2": []}}
    if q.status == "rejected":
        return MeasureOutcome(Measurements(quality=q, extra=extra), None, face_labels)
    areas = mesh.face_areas_m2()
    if not reconstructed:  # an exact mesh: its outline vertices are on the edge, its deepest vertex is exact and
        # a free polynomial degree follows its skin exactly (no noise to swing it)
        config = replace(config, box_on_outline=False, max_depth_smoothing_m=0.0, curvature_quartic=False)
    g = measure_geometry(
        mesh, face_labels, head, topology=topo, config=config, bed_rank=bed_rank, bed_face=bed_face, face_areas=areas
    )
    if isinstance(g, str):
        q.downgrade("rejected", g)
        return MeasureOutcome(Measurements(quality=q, extra=extra), None, face_labels)
    rim_sigma = 0.0
    if reconstructed:  # the steep rim's lost wall (an exact mesh has none to lose)
        corr, rim_sigma = rim_area_correction(g.values_mm["perimeter_mm"], g.values_mm["max_depth_mm"], rim_drop_m)
        extra["rim_correction"] = {
            "surface_area_mm2": round(g.values_mm["area_mm2"], 4),
            "added_mm2": round(corr, 4),
            "sigma_mm2": round(rim_sigma, 4),
            "rim_drop_mm": None if rim_drop_m is None else round(float(rim_drop_m) * 1e3, 4),
        }
        g.values_mm["area_mm2"] += corr
    depth_bias = 0.0
    if reconstructed and bspline_surface and config.max_depth_smoothing_m > 0:  # a large floor's deepest point
        depth_bias = min(max_depth_size_bias(g.values_mm["area_mm2"]), g.values_mm["max_depth_mm"])
        extra["max_depth_correction"] = {
            "smoothed_max_depth_mm": round(g.values_mm["max_depth_mm"], 4),
            "subtracted_mm": round(depth_bias, 4),
        }
        g.values_mm["max_depth_mm"] -= depth_bias
    box_tips = None
    if reconstructed and config.box_on_outline:  # the box's ends: the tips' loss and the ripple's reach
        before = {k: g.values_mm[k] for k in ("box_length_mm", "box_width_mm")}
        box_tips = _correct_box(g.values_mm)
        extra["box_correction"] = {
            k: {
                "surface_mm": round(before[k], 4),
                "added_mm": round(g.values_mm[k] - before[k], 4),
                "tip_loss_mm": round(box_tips[k], 4),
            }
            for k in before
        }
        # the corrected perimeter is the better estimate of the outline's length, so the area's tolerance
        # (0.25 mm × P) and its 1σ terms in P take it; the rim correction above was fitted on the surface's own
        # perimeter and was computed before this line, so it keeps that one
        surface_p = g.values_mm["perimeter_mm"]
        _correct_perimeter(g.values_mm, box_tips)
        extra["perimeter_correction"] = {
            "surface_mm": round(surface_p, 4),
            "added_mm": round(g.values_mm["perimeter_mm"] - surface_p, 4),
        }
    box_depth_off = None
    if reconstructed and config.max_depth_smoothing_m > 0:  # the box's bottom is the deepest vertex: its excursion
        surface_bd = g.values_mm["box_depth_mm"]
        box_depth_off = _correct_box_depth(g.values_mm, g.deepest_vertex_m, depth_bias)
        extra["box_correction"] = dict(
            extra.get("box_correction") or {},
            box_depth_mm={"surface_mm": round(surface_bd, 4), "added_mm": round(-box_depth_off, 4)},
        )
    vals = g.values_mm
    if on_geometry is not None:
        on_geometry(g)
    sigma_s = surface_sigma_m if surface_sigma_m is not None else (fit_residual_m or 0.0)
    prop = propagated_uncertainty(g, surface_sigma_m=sigma_s)
    if box_depth_off is not None:  # the corrected box depth's bottom is the smoothed floor's: the max depth's 1σ
        # (the cap's level and the floor's roughness) and the outline's placement, not the raw vertices' noise
        # and the box's own top and tilt, which the max depth does not share (BOX_DEPTH_OWN_SIGMA_MM)
        prop["box_depth_mm"] = float(
            np.sqrt(max_depth_sigma(g) ** 2 + g.median_edge_m**2 / 12.0 + (BOX_DEPTH_OWN_SIGMA_MM * 1e-3) ** 2) * 1e3
        )
    subsets: list[dict[str, float] | None] = []
    jack = {k: float("nan") for k in MEASUREMENT_KEYS}
    if transfer is not None and len(transfer.votes.keyframe_indices) >= 3:
        J = len(transfer.votes.keyframe_indices)
        ok_subsets = []
        for j in range(J):
            sub_labels = transfer.votes.labels([i for i in range(J) if i != j]).face_labels
            if np.array_equal(sub_labels, face_labels):  # the same labelling: the same numbers
                subsets.append(dict(vals))
                ok_subsets.append(dict(vals))
                continue
            sg = _subset_geometry(mesh, sub_labels, head, topo, config, g, areas)
            if reconstructed and not isinstance(sg, str):  # the same correction as the full bed's
                sg.values_mm["area_mm2"] += rim_area_correction(
                    sg.values_mm["perimeter_mm"], sg.values_mm["max_depth_mm"], rim_drop_m
                )[0]
                sub_bias = 0.0
                if bspline_surface and config.max_depth_smoothing_m > 0:
                    sub_bias = min(max_depth_size_bias(sg.values_mm["area_mm2"]), sg.values_mm["max_depth_mm"])
                    sg.values_mm["max_depth_mm"] -= sub_bias
                if box_tips is not None:
                    _correct_perimeter(sg.values_mm, _correct_box(sg.values_mm))
                if box_depth_off is not None:
                    _correct_box_depth(sg.values_mm, sg.deepest_vertex_m, sub_bias)
            subsets.append(None if isinstance(sg, str) else sg.values_mm)
            if not isinstance(sg, str):
                ok_subsets.append(sg.values_mm)
        if len(ok_subsets) == J:
            jack = jackknife_sigma(vals, ok_subsets)
        else:  # every number: the bed itself hangs on one keyframe
            q.downgrade(
                "low_confidence", f"leaving out one keyframe loses the wound bed in {J - len(ok_subsets)} of {J} cases"
            )
    # depth detection: a max depth within the surface noise's reach is no depth (the flat phantom read 1.09 mm)
    lim = depth_detection_limit(g, max_depth_sigma0(g, sigma_s), config=config)
    md = g.deepest_vertex_m  # the limit bounds the deepest vertex's noise (the smoothed max depth is lower)
    detected = not (lim["limit_m"] >= 1e-6 and md <= lim["limit_m"])  # a sub-micrometre limit: an exact surface
    hidden = hidden_relief_sigma(vals, lim["limit_m"] * 1e3) if reconstructed and not detected else 0.0
    # too few of the B-spline's knot spacings across to follow the walls (MeasurementConfig.narrow_bed_m)
    narrow = vals["box_width_mm"] < config.narrow_bed_m * 1e3
    # the model terms and the tolerance rule are for reconstructed surfaces (a surface noise is known); an
    # exact mesh (an analytic test surface) keeps the propagated quantisation alone
    model = (
        model_error_sigma(
            g,
            config=config,
            rim_sigma_mm2=rim_sigma,
            depth_bias_mm=depth_bias,
            box_tips=box_tips,
            hidden_relief_mm2=hidden,
        )
        if reconstructed
        else {}
    )
    if box_depth_off is not None and "max_depth_mm" in model:  # the size correction's own 1σ, as the max depth's
        model["box_depth_mm"] = model["max_depth_mm"]
    seg = outline_sigma(vals, segmentation_edge)  # the model mask's unsure edge (empty for given masks)
    unc = {}
    for k in MEASUREMENT_KEYS:
        j = jack[k]
        unc[k] = float(
            np.sqrt(
                prop[k] ** 2 + (0.0 if not np.isfinite(j) else j**2) + model.get(k, 0.0) ** 2 + seg.get(k, 0.0) ** 2
            )
        )
    extra["uncertainty_terms"] = {
        "jackknife": {k: (None if not np.isfinite(v) else round(v, 6)) for k, v in jack.items()},
        "propagated": {k: round(v, 6) for k, v in prop.items()},
        "model": {k: round(v, 6) for k, v in model.items()},
        "segmentation": {k: round(v, 6) for k, v in seg.items()},
        "surface_sigma_mm": round(sigma_s * 1e3, 6),
    }
    # ------------------------------------------------ quality from the geometry
    others = g.bed.others_m2
    extra["other_beds"] = {"count": len(others), "areas_mm2": [round(a * 1e6, 3) for a in others]}
    extra["bed"] = {
        "rank": g.bed.rank,
        "faces": int(np.count_nonzero(g.bed.faces)),
        "filled_holes": g.bed.filled_holes,
        "open_holes": g.bed.open_holes,
        "boundary_loops": g.boundary.loops,
        "median_edge_mm": round(g.median_edge_m * 1e3, 4),
        "deepest_vertex_mm": round(g.deepest_vertex_m * 1e3, 4),
    }
    deg = "2 with its curvature's own 4th-order term" if g.cap.curvature_quartic else str(g.cap.degree)
    extra["skin_cap"] = {
        "method": f"robust (Tukey) polynomial height field, degree {deg}, over the "
        f"boundary's plane, fitted to the skin ring from {g.cap.ring_gap_m * 1e3:g} mm outside",
        "degree": 2 if g.cap.curvature_quartic else g.cap.degree,
        "curvature_quartic": bool(g.cap.curvature_quartic),
        "ring_gap_mm": round(g.cap.ring_gap_m * 1e3, 3),
        "rim_band_offset_mm": None if g.cap.rim_offset_m is None else round(g.cap.rim_offset_m * 1e3, 4),
        "ring_points": g.cap.ring_points,
        "ring_coverage": round(g.cap.ring_coverage, 3),
        "residual_rms_mm": round(g.cap.residual_rms_m * 1e3, 4) if np.isfinite(g.cap.residual_rms_m) else None,
        "normal_camera": np.round(g.cap.axes[2], 6).tolist(),
        "turn_deg": {
            "length": round(float(np.degrees(g.skin_turn_rad[0])), 3),
            "width": round(float(np.degrees(g.skin_turn_rad[1])), 3),
        },
    }
    # the box's thickness from the smoothed floor of a bed the surface follows (≥ narrow_bed_m across) is the
    # floor's depth to its own 1σ, held to its 1 mm by its own 2σ below, whether or not that depth is
    # distinguishable from none (session 8: on the family's 28 such undetected beds it read −0.56 … +0.50 mm,
    # 2σ 0.5–0.7 mm, but a wrapped wound's +2.4 mm with 2σ 9.6 mm; the 26 narrower −0.98 … +0.16 mm, kept to the rule)
    undetectable = DEPTH_KEYS
    if box_depth_off is not None and bspline_surface and not narrow:
        undetectable = tuple(k for k in DEPTH_KEYS if k != "box_depth_mm")
    extra["depth_detection"] = {
        "detected": detected,
        "limit_mm": round(lim["limit_m"] * 1e3, 4),
        "sigma_term_mm": round(lim["sigma_term_m"] * 1e3, 4),
        "ring_term_mm": round(lim["ring_term_m"] * 1e3, 4),
        "applies_to": list(undetectable),
        "hidden_relief_area_sigma_mm2": round(hidden, 4),
    }
    if not detected:  # the depths, the volume and the box's thickness: noise alone reads them; the outline is fine
        named = (
            "max depth, mean depth, volume and box depth"
            if "box_depth_mm" in undetectable
            else "max depth, mean depth and volume"
        )
        q.downgrade(
            "low_confidence",
            f"no measurable depth: the deepest point ({md * 1e3:.2f} mm) is below the "
            f"detection limit ({lim['limit_m'] * 1e3:.2f} mm, the surface noise's reach); {named} cannot "
            f"be told from a flat bed's",
            keys=undetectable,
        )
    for k, turn in zip(CLINICAL_EXTENT_KEYS, g.skin_turn_rad):
        if reconstructed and turn > config.max_skin_turn_rad:
            q.downgrade(
                "low_confidence",
                f"the skin curves by {np.degrees(turn):.0f}° across the wound's "
                f"{k.removesuffix('_mm')} (more than {np.degrees(config.max_skin_turn_rad):.0f}°: a wound "
                f"wrapped round a limb): its extent along the skin is uncertain",
                keys=(k,),
            )
    if reconstructed and bspline_surface and detected and narrow:
        q.downgrade(
            "low_confidence",
            f"the wound bed is only {vals['box_width_mm']:.1f} mm across, fewer than "
            f"{config.narrow_bed_m * 1e3:g} mm (four of the surface's 2 mm knot spacings): the smooth "
            f"surface cannot follow its walls, so its area (the walls' surface), depths and volume are "
            f"uncertain",
            keys=("area_mm2",) + DEPTH_KEYS,
        )
    extra["head_direction"]["on_skin_plane_camera"] = np.round(g.length_axis_m, 6).tolist()
    extra["raw_boundary_length_mm"] = round(g.boundary.raw_length_m * 1e3, 4)
    if g.negative_volume_mm3 > 0.05 * max(vals["volume_mm3"], 1e-9) and g.negative_volume_mm3 > 1.0:
        extra["raised_volume_mm3"] = round(g.negative_volume_mm3, 3)
    if others and others[0] >= config.similar_bed_ratio * g.bed.area_m2:  # every number: which bed is the wound?
        q.downgrade(
            "low_confidence",
            f"several wound beds of similar size ({len(others) + 1} regions; the next "
            f"is {100 * others[0] / g.bed.area_m2:.0f} % of the measured one)",
        )
    extra["bed"]["steep_wall_fraction"] = round(g.steep_fraction, 4)
    if g.steep_fraction > config.steep_wall_limit:  # rounded walls move all but the rim's length (STEEP_WALL_KEYS)
        q.downgrade(
            "low_confidence",
            f"steep wound walls ({100 * g.steep_fraction:.0f} % of the bed is steeper "
            f"than {config.steep_wall_deg:g}°): the surface model rounds them off, so area, depth and "
            f"volume read low",
            keys=STEEP_WALL_KEYS,
        )
    if g.boundary.touches_mesh_border:  # every number: the wound may go on past the surface
        q.downgrade("low_confidence", "the wound reaches the edge of the reconstructed surface")
    if g.bed.open_holes:  # the inside's numbers (skin or missed wound in the hole); the outer outline's are whole
        q.downgrade(
            "low_confidence",
            f"the wound bed has {g.bed.open_holes} large hole(s) of skin inside it",
            keys=BED_INSIDE_KEYS,
        )
    if g.head_on_plane < 0.3:  # only length and width use the head direction
        q.downgrade(
            "low_confidence",
            "the head direction is nearly perpendicular to the skin; length and "
            "width follow the boundary's principal axis instead",
            keys=CLINICAL_EXTENT_KEYS,
        )
    # the skin cap: the depths below it and the volume under it (area, perimeter and box are taken on the
    # mesh; length and width follow the cap's slope only to second order)
    if not np.isfinite(g.cap.residual_rms_m) or g.cap.ring_coverage < config.ring_coverage_limit:
        q.downgrade(
            "low_confidence",
            f"little skin visible around the wound ({100 * g.cap.ring_coverage:.0f} % of "
            f"the directions): depth and volume are uncertain",
            keys=CAP_KEYS,
        )
    elif g.cap.residual_rms_m > config.cap_residual_limit_m:
        q.downgrade(
            "low_confidence",
            f"the skin around the wound is irregular (cap fit residual {g.cap.residual_rms_m * 1e3:.2f} mm)",
            keys=CAP_KEYS,
        )
    if fit_residual_m is not None and fit_residual_m > config.fit_residual_limit_m:  # every number: a noisy surface
        q.downgrade("low_confidence", f"surface-fit residual high ({fit_residual_m * 1e3:.2f} mm)")
    if transfer is not None:
        d = transfer.diagnostics
        cut = d.border_cut
        if cut:  # every number: part of the wound may be unseen
            q.downgrade("low_confidence", f"wound cut by the image border in keyframe(s) {', '.join(map(str, cut))}")
        ma = d.min_agreement
        if ma is not None and ma < config.agreement_limit:  # every number: the outline itself is in doubt
            worst = min((x for x in d.keyframes if x.agreement_iou is not None), key=lambda x: x.agreement_iou)
            q.downgrade(
                "low_confidence",
                f"masks disagree between keyframes (keyframe {worst.index} overlaps the consensus by {100 * ma:.0f} %)",
            )
        if transfer.votes is not None:
            _, covered = transfer.votes.vertex_votes()
            cov = float(covered[g.bed_vertices].mean())
            extra["bed_depth_coverage"] = round(cov, 4)
            if cov < config.coverage_limit:  # every number: the bed's surface is partly interpolated
                q.downgrade(
                    "low_confidence",
                    f"little depth coverage on the wound bed ({100 * cov:.0f} % of it has depth readings nearby)",
                )
        extra["transfer"] = d.to_dict()
    # a number is vouched for only when what the surface model and the head axis may add (2σ of the model
    # terms, with a model mask's edge term) lies within the tolerance it is held to; the noise terms were
    # judged by the rules above
    held_out = set()
    t_area = number_tolerance("area_mm2", vals)
    m_area = model.get("area_mm2", 0.0)
    if (
        hidden > 0
        and 2.0 * m_area > t_area  # the depth the surface cannot see would add surface (HIDDEN_RELIEF_*),
        and hidden >= np.sqrt(max(m_area**2 - hidden**2, 0.0))
    ):  # and it is the model's largest share
        held_out.add("area_mm2")
        q.downgrade(
            "low_confidence",
            f"area_mm2: the bed's depth is below the detection limit "
            f"({lim['limit_m'] * 1e3:.2f} mm), and a bed {vals['box_length_mm']:.1f} × "
            f"{vals['box_width_mm']:.1f} mm that deep has up to "
            f"{100 * hidden / max(HIDDEN_RELIEF_SIGMA_FRACTION * vals['area_mm2'], 1e-12):.0f} % more "
            f"surface than a flat one: its area is uncertain (the surface model's 2σ {2.0 * m_area:.2f}, "
            f"{2.0 * hidden:.2f} of it this, against the tolerance {t_area:.2f})",
            keys=("area_mm2",),
        )
    rule_keys = TOLERANCE_RULE_KEYS + (("box_depth_mm",) if box_depth_off is not None else ())
    for k in rule_keys if reconstructed else ():
        t = number_tolerance(k, vals)
        if t is None or k in held_out:
            continue
        # the model mask's edge doubt (empty for given masks) is judged with the model terms: an area the
        # mask's outline could move past its tolerance is not vouched for (issue 12, docs/segmentation.md §16)
        judged = float(np.hypot(model.get(k, 0.0), seg.get(k, 0.0)))
        if k not in WHOLE_SIGMA_RULE_KEYS and 2.0 * judged > t:  # (the whole 1σ holds the model's)
            held_out.add(k)
            if 2.0 * model.get(k, 0.0) > t:
                q.downgrade(
                    "low_confidence",
                    f"{k}: the surface model's 2σ ({2.0 * model[k]:.2f}: steep walls "
                    f"rounded, the rim, the outline's offset, head axis, the floor's size) exceeds the "
                    f"tolerance it is held to ({t:.2f})",
                    keys=(k,),
                )
            else:
                q.downgrade(
                    "low_confidence",
                    f"{k}: the segmentation mask's edge could move it by more than its "
                    f"tolerance (2σ of the surface model and the mask's edge {2.0 * judged:.2f}, of which the "
                    f"edge {2.0 * seg[k]:.2f}, against {t:.2f})",
                    keys=(k,),
                )
        elif k in WHOLE_SIGMA_RULE_KEYS and 2.0 * unc[k] > t:
            held_out.add(k)
            q.downgrade(
                "low_confidence",
                f"{k}: its 2σ ({2.0 * unc[k]:.2f}) exceeds the tolerance it is held to "
                f"({t:.2f})"
                + (
                    " (the skin's level over the wound or the floor's roughness)"
                    if k in ("max_depth_mm", "box_depth_mm")
                    else ""
                ),
                keys=(k,),
            )
    if (
        "max_depth_mm" in held_out and box_depth_off is None
    ):  # the box's thickness reaches down to the same deepest point: the family's box
        # depths outside 1 mm (+1.2 … +1.4 mm) all came with a max depth whose 2σ exceeded 0.5 mm
        q.downgrade(
            "low_confidence",
            "the box's depth reaches down to the deepest point, whose maximum depth is not vouched for",
            keys=("box_depth_mm",),
        )
    m = Measurements(
        **{k: float(vals[k]) for k in MEASUREMENT_KEYS},
        uncertainty=unc,
        area_sdc_mm2=SDC_FACTOR * unc["area_mm2"],
        quality=q,
        extra=extra,
    )
    return MeasureOutcome(m, g, face_labels, subsets)


def number_tolerance(key: str, vals: dict) -> float | None:
    """The tolerance a number is held to (issue 11), from the measured values (mm, mm², mm³)."""
    if key == "area_mm2":
        return max(0.02 * vals["area_mm2"], 0.25 * vals["perimeter_mm"])
    if key == "perimeter_mm":
        return 0.03 * vals["perimeter_mm"]
    if key in ("length_mm", "width_mm"):
        return 1.5
    if key == "max_depth_mm":
        return 0.5
    if key == "volume_mm3":
        return max(0.05 * vals["volume_mm3"], 0.1 * vals["area_mm2"])
    if key.startswith("box_"):
        return 1.0
    return None


#: model-error terms of the 1σ, fitted on phantom-family seeds 1000-1015 (session 4) and refitted with the rim
#: correction below on 1000-1015 + 2000-2029 (session 5; ground-truth masks, docs/measurements.md)
WALL_FACTOR_BASE = 0.01  # what the rim correction leaves of the wall's rounding: σ = c · perimeter · max depth, with
WALL_FACTOR_SLOPE = 0.2  # c = 0.01 + 0.2 · max(0, r − 0.5), r = perimeter · max depth / area ("deep for its size"):
WALL_FACTOR_MAX = 0.15  # deep bowls for their size scatter ±5 % about the corrected area (their surface is rough)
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
MAX_DEPTH_FLOOR_SIGMA_FACTOR = 0.6  # the floor roughness's share in the max depth's 1σ (max_depth_sigma)
MAX_DEPTH_SIZE_BIAS_M = 0.0001
MAX_DEPTH_SIZE_BIAS_AREA_MM2 = 300.0
MAX_DEPTH_SIZE_SIGMA_FRACTION = 0.5
#: the outline's coherent offset against the true edge (its mean over the whole loop): RMS 0.074 mm over the
#: 46 tuning members (the labelled edge runs 0.04 mm outside on average) → area σ = this × perimeter
OUTLINE_OFFSET_SIGMA_M = 0.000075
HEAD_ANGLE_SIGMA_RAD = np.deg2rad(1.5)  # the image's up is the head to ±1.5° (hand roll)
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
PERIMETER_SIGMA_FRACTION = 0.008  # the corrected perimeter's residual share
PERIMETER_SIGMA_FRACTION_UNCORRECTED = 0.012  # session 5's share, for a perimeter left uncorrected (no box_on_outline)
#: the outline's tips and short wiggles that the labelled mesh rounds off (session 5, tuning members): 6 of 8
#: outlines under 60 mm long read 1.3-3.5 mm short (−3 … −9 %) whatever the smoothing window (5 or 10 edges
#: differ by +1 %), the long ones ±1 %: a fixed 0.5 mm in the perimeter's 1σ (it takes out the one perimeter ok
#: outside 3 %; 1 mm would cover 93 % at 2σ instead of 89 % but vouch for 58 % of the right ones instead of 83 %)
PERIMETER_TIP_SIGMA_MM = 0.5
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
#: the box depth from the smoothed floor (:func:`_correct_box_depth`) shares the max depth's error but for the box's own
#: top and tilt: its error less the max depth's was 0.20 mm RMS on the 61 tuning members with a depth (+0.5 … +0.8 mm
#: on the deepest, 8-12 mm), a 1σ term of its own
BOX_DEPTH_OWN_SIGMA_MM = 0.2
BOX_RIPPLE_OFFSET_MM = 0.3
BOX_TIP_SIGMA_FRACTION = 0.3
BOX_RIPPLE_SIGMA_MM = 0.1
AREA_SIGMA_FRACTION = 0.005


#: The hidden relief (session 8).  A bed whose depth is below the detection limit L may still be up to L deep:
#: the surface cannot tell, and on a narrow bed it cannot even follow what depth there is (a 3 mm wide, 1 mm deep
#: bowl read 0.27 mm on the B-spline surface, its raw depth 0.29 mm).  Depth adds surface: an elliptic paraboloid
#: bowl of depth D and half-axes a, b has ≈ ε = ½ D² (1/a² + 1/b²) more area than its opening (small slopes), so
#: the area of an undetected bed is short by anything from 0 to ε(L)·A.  With the depth uniform on [0, L] the
#: shortfall ∝ D² has the 1σ √(1/5 − 1/9) ε(L)·A = 0.30 ε(L)·A (not fitted: the prior's own spread).  On the
#: family's 210 members of sessions 5–7 the beds under 4 mm across with an undetected depth of 1–1.5 mm read their
#: area −9 … −19 % `ok` (all but one within the generous 0.25 mm × perimeter of a small wound, by luck), while
#: the flat ones of the same width read +2 … +8 %: the two cannot be told apart from the surface, so neither is
#: vouched for.  a, b are half the box's length and width; ε is capped at 1, where the small-slope form no
#: longer holds (a mean squared slope of 2) and the term alone exceeds any area tolerance.  An undetected bed
#: 4–8 mm wide is left to this term rather than to the narrow-bed rule: its depth is known to be below L, which
#: bounds what the surface can have missed, where a detected narrow bed's depth has no such bound.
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


def _level_sigma_mm(g: Geometry) -> float:
    """The skin cap's level over the bed, 1σ (mm): the skin ring's residual RMS (0 when there is no ring)."""
    rms = g.cap.residual_rms_m
    return float(rms * 1e3) if np.isfinite(rms) else 0.0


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


def _correct_box_depth(values_mm: dict, deepest_vertex_m: float, depth_bias_mm: float) -> float:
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


def _correct_perimeter(values_mm: dict, box_tips: dict[str, float]) -> None:
    """Add the perimeter's correction to ``values_mm`` in place, from the box's tip losses (both extents)."""
    tip = box_tips["box_length_mm"] + box_tips["box_width_mm"]
    values_mm["perimeter_mm"] = max(
        values_mm["perimeter_mm"] + perimeter_correction(values_mm["perimeter_mm"], tip), 0.0
    )


def _correct_box(values_mm: dict) -> dict[str, float]:
    """Add the box length's and width's correction to ``values_mm`` in place → each one's tip loss (mm)."""
    L, W = values_mm["box_length_mm"], values_mm["box_width_mm"]
    (cl, tl), (cw, tw) = box_extent_correction(L, W), box_extent_correction(W, L)
    values_mm["box_length_mm"] = max(L + cl, 0.0)
    values_mm["box_width_mm"] = max(W + cw, 0.0)
    return {"box_length_mm": tl, "box_width_mm": tw}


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


def _subset_geometry(mesh, face_labels, head, topo, config, full: Geometry, areas) -> Geometry | str:
    """The same bed in a re-voted labelling: the region overlapping the full bed most."""
    n, lab = topo.components(face_labels)
    if n == 0:
        return "no wound faces"
    ov = np.bincount(lab[full.bed.faces & (lab >= 0)], minlength=n)
    if ov.max() == 0:
        return "the bed vanished"
    face = int(np.flatnonzero((lab == int(np.argmax(ov))) & full.bed.faces)[0])
    # the full bed's ring (the rim check's choice) for every subset: one cap fit instead of two,
    # and a subset does not flip between rings on noise (pis4: measurement 0.64 s → 0.55 s CPU)
    from dataclasses import replace

    sub_config = replace(config, ring_gap_m=full.cap.ring_gap_m or config.ring_gap_m, rim_band_m=0.0)
    return measure_geometry(
        mesh,
        face_labels,
        head,
        topology=topo,
        config=sub_config,
        bed_face=face,
        face_areas=areas,
        box_normals=full.box_normals,
    )
