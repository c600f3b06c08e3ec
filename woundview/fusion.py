"""Fusion: the kept keyframes' depth lifted to points in the reference camera frame, cropped, outliers removed.

The region is a sphere around the wound: its centre and radius come from the
wound mask of the reference keyframe (any keyframe's mask when the reference
has none), else from a centred region of the reference image.  The sphere is
``crop_scale`` × the wound's radius + ``crop_margin_m`` so that the skin
around the wound edge is part of the surface (the edge is where measurements
start, and the evaluation sphere of the issue is 1.25 × radius + 5 mm).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .errors import ReconstructionError
from .keyframes import wound_region
from .registration import KeyframeResult
from .types import Capture, RGBDFrame, apply, invert_rigid

log = logging.getLogger(__name__)

__all__ = ["FusionOptions", "FusedCloud", "fuse_keyframes", "frame_points", "rim_steepness"]


@dataclass(frozen=True)
class FusionOptions:
    """crop_scale, crop_margin_m: the crop sphere's radius = crop_scale × wound radius + crop_margin_m.
    depth_max_m: farther depth is ignored.
    edge_jump_m: a pixel whose depth differs from a 4-neighbour's by more than this is a flying pixel
        at a depth edge and is dropped.
    outlier_neighbours, outlier_std_ratio: Open3D's statistical outlier removal.
    centre_fraction: without a mask, the wound region is a centred ellipse of this fraction of the image.
    min_points: fewer fused points than this → ReconstructionError.
    max_points: a denser cloud is thinned by a fixed-seed random subsample first (bounded meshing time).
    """

    crop_scale: float = 1.5
    crop_margin_m: float = 0.008
    depth_max_m: float = 3.0
    edge_jump_m: float = 0.004
    outlier_neighbours: int = 20
    outlier_std_ratio: float = 2.5
    centre_fraction: float = 0.5
    min_points: int = 200
    max_points: int = 150_000


@dataclass
class FusedCloud:
    """Fused points in the reference camera frame (metres) with RGB colours and their origin."""

    points_m: np.ndarray
    colors: np.ndarray
    keyframe_of_point: np.ndarray  # frame index each point came from
    region_centre_m: np.ndarray
    region_radius_m: float  # the wound's radius (the crop sphere is larger, see FusionOptions)
    crop_radius_m: float
    points_per_keyframe: dict[int, int] = field(default_factory=dict)
    outliers_removed: int = 0
    rim_steepness: dict | None = None  # see rim_steepness(); None without wound masks

    def __len__(self) -> int:
        return len(self.points_m)


def frame_points(
    frame: RGBDFrame,
    intr,
    *,
    region: np.ndarray | None = None,
    depth_max_m: float = 3.0,
    edge_jump_m: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Back-project a frame's valid depth → (points (N, 3) camera frame, colours (N, 3), flat pixel ids)."""
    d = frame.depth_m
    valid = (d > 0) & (d < depth_max_m)
    if edge_jump_m is not None:
        jump = np.zeros_like(valid)
        dx = np.abs(np.diff(d, axis=1)) > edge_jump_m
        dy = np.abs(np.diff(d, axis=0)) > edge_jump_m
        jump[:, 1:] |= dx
        jump[:, :-1] |= dx
        jump[1:, :] |= dy
        jump[:-1, :] |= dy
        valid &= ~jump
    if region is not None:
        valid &= region
    v, u = np.nonzero(valid)
    return intr.backproject(u, v, d[v, u].astype(float)), frame.color[v, u], v * d.shape[1] + u


def _region_sphere(
    capture: Capture,
    keyframes: Sequence[tuple[int, KeyframeResult]],
    masks: dict[int, np.ndarray] | None,
    opts: FusionOptions,
) -> tuple[np.ndarray, float]:
    intr = capture.intrinsics
    have_masks = bool(masks)
    for pos, kf in keyframes:
        f = capture.frames[pos]
        if have_masks and not (f.index in masks and masks[f.index].any()):
            continue
        region = wound_region(f, masks, opts.centre_fraction)
        pts, _, _ = frame_points(f, intr, region=region, depth_max_m=opts.depth_max_m)
        if len(pts) < 20:
            continue
        pts = apply(kf.T_reference_keyframe, pts)
        centre = np.median(pts, axis=0)
        radius = float(np.percentile(np.linalg.norm(pts - centre, axis=1), 99))
        return centre, radius
    what = "wound masks" if have_masks else "centred region"
    raise ReconstructionError(
        f"no valid depth in the wound region ({what}) of the keyframes "
        f"{[capture.frames[p].index for p, _ in keyframes]}: nothing to reconstruct"
    )


def fuse_keyframes(
    capture: Capture,
    keyframes: Sequence[tuple[int, KeyframeResult]],
    *,
    masks: dict[int, np.ndarray] | None = None,
    options: FusionOptions | None = None,
) -> FusedCloud:
    """Fuse the kept keyframes ((position, result) pairs, the reference first) into one cropped cloud."""
    from ._o3d import open3d

    opts = options or FusionOptions()
    kept = [(p, k) for p, k in keyframes if k.kept]
    if not kept:
        raise ReconstructionError("no keyframe was kept by registration: nothing to fuse")
    centre, radius = _region_sphere(capture, kept, masks, opts)
    crop = opts.crop_scale * radius + opts.crop_margin_m
    intr = capture.intrinsics
    P, C, K = [], [], []
    per: dict[int, int] = {}
    for pos, kf in kept:
        f = capture.frames[pos]
        T = kf.T_reference_keyframe
        # only pixels whose rays can reach the crop sphere: its projected bounding box in this frame
        c_kf = apply(invert_rigid(T), centre[None])[0]
        region = None
        if c_kf[2] > crop:
            uv = intr.project(c_kf[None])[0]
            r_px = 1.2 * max(intr.fx, intr.fy) * crop / (c_kf[2] - crop)
            H, W = f.shape
            region = np.zeros((H, W), bool)
            u0, u1 = int(max(0, uv[0] - r_px)), int(min(W, uv[0] + r_px + 1))
            v0, v1 = int(max(0, uv[1] - r_px)), int(min(H, uv[1] + r_px + 1))
            region[v0:v1, u0:u1] = True
        pts, col, _ = frame_points(f, intr, region=region, depth_max_m=opts.depth_max_m, edge_jump_m=opts.edge_jump_m)
        pts = apply(T, pts)
        inside = np.linalg.norm(pts - centre, axis=1) <= crop
        P.append(pts[inside])
        C.append(col[inside])
        K.append(np.full(int(inside.sum()), f.index))
        per[f.index] = int(inside.sum())
    points = np.concatenate(P)
    colors = np.concatenate(C)
    src = np.concatenate(K)
    if len(points) > opts.max_points:
        keep = np.sort(np.random.default_rng(0).choice(len(points), opts.max_points, replace=False))
        points, colors, src = points[keep], colors[keep], src[keep]
    removed = 0
    if len(points) > opts.outlier_neighbours + 1:
        from .determinism import run_pinned

        o3d = open3d()

        def inliers(points):  # Open3D's routine as under the process-wide pin (determinism.run_pinned)
            pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
            return np.array(
                pc.remove_statistical_outlier(opts.outlier_neighbours, opts.outlier_std_ratio)[1], dtype=np.int64
            )

        idx = run_pinned(inliers, points)
        removed = len(points) - len(idx)
        points, colors, src = points[idx], colors[idx], src[idx]
    if len(points) < opts.min_points:
        raise ReconstructionError(
            f"only {len(points)} valid depth points in the wound region "
            f"(need {opts.min_points}): too little depth to reconstruct"
        )
    log.info("fused %d points from %d keyframes (%d outliers removed)", len(points), len(kept), removed)
    rim = None
    if masks:
        rim = rim_steepness(
            [(capture.frames[p], k.T_reference_keyframe, masks.get(capture.frames[p].index)) for p, k in kept], intr
        )
    return FusedCloud(points, colors.astype(np.uint8), src, centre, radius, crop, per, removed, rim)


def rim_steepness(
    views,
    intr,
    *,
    neighbourhood_m: float = 0.004,
    inside_m: tuple[float, float] = (0.0005, 0.002),
    steep_deg: float = 60.0,
    max_samples: int = 300,
) -> dict | None:
    """How steeply the wound's wall falls at its rim, from the keyframes' raw depth and masks (no surface fit).

    ``views``: (frame, T_reference_keyframe, mask or None) per keyframe.  Along each mask's outline
    (sampled on the skin just outside it), the skin around is a plane fitted to the raw points outside
    the mask within ``neighbourhood_m``; the wall's drop is the median depth below that plane of the
    raw points inside the mask between ``inside_m`` from the rim (in the plane), and its steepness
    atan(drop / their median distance).  A height field rounds a steep rim; these raw points do not.
    Returns {"samples", "drop_mm_median", "steepness_deg_median", "steepness_deg_p90",
    "steep_fraction" (samples steeper than ``steep_deg``), "steep_deg"} or None when no sample was made.
    """
    from scipy.spatial import cKDTree

    angles, drops = [], []
    for frame, T, mask in views:
        if mask is None or not np.asarray(mask).any():
            continue
        M = np.asarray(mask, bool)
        d = frame.depth_m
        valid = (d > 0) & np.isfinite(d)
        zmed = float(np.median(d[M & valid])) if (M & valid).any() else 0.0
        if zmed <= 0:
            continue
        px = zmed / max(intr.fx, intr.fy)  # metres per pixel at the wound
        reach = int(np.ceil(neighbourhood_m / px)) + 1
        band = _dilate(M, reach) & ~_erode(M, reach) & valid
        v, u = np.nonzero(band)
        if len(v) < 50:
            continue
        pts = apply(T, intr.backproject(u, v, d[v, u].astype(float)))
        inside = M[v, u]
        ring = band & ~M & _dilate(M, 1)  # the skin pixels touching the outline
        rv, ru = np.nonzero(ring)
        if len(rv) == 0:
            continue
        step = max(1, len(rv) // max_samples)
        samples = apply(T, intr.backproject(ru[::step], rv[::step], d[rv[::step], ru[::step]].astype(float)))
        a, dr = _rim_samples(
            pts, inside, samples, T[:3, 3], cKDTree(pts).query_ball_point(samples, neighbourhood_m), inside_m
        )
        angles += a
        drops += dr
    if not angles:
        return None
    a = np.asarray(angles)
    return {
        "samples": int(len(a)),
        "drop_mm_median": round(1e3 * float(np.median(drops)), 4),
        "steepness_deg_median": round(float(np.median(a)), 3),
        "steepness_deg_p90": round(float(np.percentile(a, 90)), 3),
        "steep_fraction": round(float(np.mean(a > steep_deg)), 4),
        "steep_deg": float(steep_deg),
    }


def _dilate(mask: np.ndarray, iterations: int) -> np.ndarray:
    """``scipy.ndimage.binary_dilation(mask, iterations=iterations)`` (the 4-connected cross), by OpenCV.

    The same pixels (tests/test_fusion_rim.py), about fifty times faster on a 640×480 mask."""
    import cv2

    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    return cv2.dilate(np.asarray(mask, np.uint8), cross, iterations=int(iterations)).astype(bool)


def _erode(mask: np.ndarray, iterations: int) -> np.ndarray:
    """``scipy.ndimage.binary_erosion(mask, iterations=iterations)``: outside the image counts as background."""
    import cv2

    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    return cv2.erode(
        np.asarray(mask, np.uint8), cross, iterations=int(iterations), borderType=cv2.BORDER_CONSTANT, borderValue=0
    ).astype(bool)


def _rim_samples(
    pts: np.ndarray, inside: np.ndarray, samples: np.ndarray, cam: np.ndarray, neighbours, inside_m: tuple[float, float]
) -> tuple[list[float], list[float]]:
    """Each rim sample's (steepness °, drop m) from its ball of raw points (:func:`rim_steepness`), all at once.

    Per sample: the skin plane through the mean of the ball's points outside the mask, its normal the least-
    variance direction of their scatter (towards the camera); the drop is the median depth below it of the ball's
    points inside the mask between ``inside_m`` from the sample (in the plane).  Samples with fewer than 10
    outside points, 5 inside points or 5 selected points give nothing.
    """
    counts = np.fromiter((len(nb) for nb in neighbours), np.int64, len(samples))
    if not counts.sum():
        return [], []
    idx = np.concatenate([np.asarray(nb, np.int64) for nb in neighbours])
    owner = np.repeat(np.arange(len(samples)), counts)
    ins = inside[idx]
    n_out = np.bincount(owner[~ins], minlength=len(samples))
    n_in = np.bincount(owner[ins], minlength=len(samples))
    ok = (n_out >= 10) & (n_in >= 5)
    keep = ok[owner]
    idx, owner, ins = idx[keep], owner[keep], ins[keep]
    P = pts[idx]
    o_out = owner[~ins]
    Po = P[~ins]
    cnt = np.maximum(n_out, 1)[:, None]
    c = np.stack([np.bincount(o_out, Po[:, k], len(samples)) for k in range(3)], axis=1) / cnt
    X = Po - c[o_out]
    S = np.zeros((len(samples), 3, 3))
    for i in range(3):
        for j in range(i, 3):
            S[:, i, j] = S[:, j, i] = np.bincount(o_out, X[:, i] * X[:, j], len(samples))
    S[~ok] = np.eye(3)
    n = np.linalg.eigh(S)[1][:, :, 0]  # the smallest eigenvalue's vector: the plane's normal
    n[np.einsum("ij,ij->i", n, cam - c) < 0] *= -1
    o_in = owner[ins]
    Pi = P[ins]
    ni = n[o_in]
    below = np.einsum("ij,ij->i", c[o_in] - Pi, ni)
    rel = Pi - samples[o_in]
    dist = np.linalg.norm(rel - np.einsum("ij,ij->i", rel, ni)[:, None] * ni, axis=1)
    sel = (dist >= inside_m[0]) & (dist <= inside_m[1])
    o_sel, below, dist = o_in[sel], below[sel], dist[sel]
    n_sel = np.bincount(o_sel, minlength=len(samples))
    good = np.flatnonzero(ok & (n_sel >= 5))  # in sample order, as a loop over the samples gives them
    drop, dmed = _group_medians(o_sel, below, n_sel)[good], _group_medians(o_sel, dist, n_sel)[good]
    angles = np.degrees(np.arctan2(np.maximum(drop, 0.0), dmed))
    return [float(a) for a in angles], [float(x) for x in drop]


def _group_medians(group: np.ndarray, values: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """np.median of ``values`` per group id (0..len(counts)-1; NaN for an empty group)."""
    order = np.lexsort((values, group))
    v = values[order]
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    out = np.full(len(counts), np.nan)
    has = counts > 0
    lo = start[has] + (counts[has] - 1) // 2
    hi = start[has] + counts[has] // 2
    out[has] = (v[lo] + v[hi]) / 2.0  # np.median's middle element, or the mean of the middle two
    return out
