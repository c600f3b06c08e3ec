"""The box dimensions: the minimum-volume box of the bed (its vertices inside the outline and the outline on
the skin cap), largest extent first."""

from __future__ import annotations

import numpy as np

from .boundary import Boundary
from .config import MeasurementConfig
from .skin_cap import SkinCap


# kept over cv2.minAreaRect: it works in float32 (1.5e-7 relative on a 60 mm outline) and took 10 ms vs 1.5 ms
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


# kept over trimesh.bounds.oriented_bounds: on 2000 bed vertices its box was 3.4 % thicker (not the minimum)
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
    return box_search(points)[0]


def box_search(points: np.ndarray, normals: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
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
