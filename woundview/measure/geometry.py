"""The measurements of one labelling in metres: :func:`measure_geometry`.

Perimeter = the smoothed boundary's arc length (on the skin cap, ``perimeter_on_cap``); area = the sum of
the bed's triangle areas; box = :mod:`woundview.measure.box`; mean depth = the depth below the cap averaged
over the bed's surface area; volume = ∫∫ (f − z_bed) dx dy over the bed's projection.  Clinical length /
width: the head-to-toe direction on the skin gives x, the perpendicular on the boundary's plane y; length =
the extent of the smoothed boundary along x, measured as arc length along the cap on the line through its
two extreme points; width likewise along y.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace

import numpy as np

from ..errors import InputError, MeasurementError
from ..types import Mesh
from .boundary import BedSelection, Boundary, measure_boundary, select_bed
from .box import box_points, box_search
from .config import HeadDirection, MeasurementConfig
from .curve import periodic_spline, spline_length
from .skin_cap import SkinCap, fit_skin_cap
from .topology import MeshTopology

#: numpy 2 renamed trapz (deprecated there) to trapezoid; numpy 1.26 has only trapz
_trapezoid = np.trapezoid if hasattr(np, "trapezoid") else np.trapz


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
    arc = float(_trapezoid(np.sqrt(1 + g**2), s))
    return arc, float(abs(np.arctan(g[-1]) - np.arctan(g[0])))


def _head_on_skin(h: np.ndarray, boundary_m: np.ndarray, spec: str) -> np.ndarray:
    """The head direction as a direction on the skin plane (reference camera frame).

    ``image-*`` specs name a direction *in the image* ("the top of the image toward the head"): on the
    skin it is the direction that the camera sees along that image axis — the skin plane cut by the plane
    through the camera centre, the wound's centre and ``h`` — not ``h`` projected along the skin's normal.
    The two agree for a view square onto the skin and part when the reference view is oblique (then the
    normal projection turns the axis, and a diagonal wound's length and width with it).  An explicit X,Y,Z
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
) -> Geometry:
    """The measurements of one labelling.

    Raises :class:`~woundview.errors.MeasurementError` (why) when there are none: no wound face, too few bed
    faces, no open boundary.  A bad ``bed_rank`` / ``bed_face`` is the caller's :class:`InputError`.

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
        raise MeasurementError("no wound faces on the mesh")
    if np.count_nonzero(bed.faces) < config.min_bed_faces:
        raise MeasurementError(
            f"the wound bed has only {np.count_nonzero(bed.faces)} face(s) (fewer than {config.min_bed_faces})"
        )
    try:
        boundary = measure_boundary(mesh, bed.faces, topology=topo, config=config)
    except InputError as exc:
        raise MeasurementError(str(exc)) from exc
    h = _head_on_skin(np.asarray(head.vector_camera, float), boundary.smoothed_m, head.spec)
    cap, head_norm = fit_skin_cap(mesh, bed.faces, boundary.smoothed_m, h, config=config)
    bf_mesh = mesh.faces[bed.faces]
    vids, bf = np.unique(bf_mesh, return_inverse=True)  # bf: the bed's faces in bed-vertex numbering
    bf = bf.reshape(-1, 3)
    V = mesh.vertices_m[vids]
    # depth and volume (bed vertices only)
    q = cap.to_local(V)
    ext, box_cands = box_search(box_points(cap, q, boundary, config), box_normals)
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
    # vertical and rounds them off (docs/measurements.md, "Steep walls")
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


def subset_geometry(
    mesh: Mesh,
    face_labels: np.ndarray,
    head: HeadDirection,
    topo: MeshTopology,
    config: MeasurementConfig,
    full: Geometry,
    areas: np.ndarray,
) -> Geometry:
    """The same bed in a re-voted labelling: the region overlapping the full bed most (MeasurementError: none)."""
    n, lab = topo.components(face_labels)
    if n == 0:
        raise MeasurementError("no wound faces")
    ov = np.bincount(lab[full.bed.faces & (lab >= 0)], minlength=n)
    if ov.max() == 0:
        raise MeasurementError("the bed vanished")
    face = int(np.flatnonzero((lab == int(np.argmax(ov))) & full.bed.faces)[0])
    # the full bed's ring (the rim check's choice) for every subset: one cap fit instead of two,
    # and a subset does not flip between rings on noise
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
