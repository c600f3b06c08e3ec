"""Corrections by touch, as plain geometry: where a tap lands, and how it changes a wound mask.

A tap on the mesh is a ray (viser gives origin and direction, not a hit):
:func:`ray_mesh_hit` intersects it with the mesh on the server.  The hit is
projected into each keyframe (:func:`project_to_keyframes`) and each mask is
edited at that pixel with :func:`grow_region` (a region grown from the tap that
stops at the wound's colour and geometry edge); the pipeline then re-runs only
label transfer and measurement on the edited masks, and :func:`edited_verdict`
makes sure the edit alone never improves the verdict.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..errors import InputError
from ..io import lab8
from ..types import QUALITY_STATUSES, CameraIntrinsics, Mesh, apply, invert_rigid

EditMode = Literal["add", "remove"]


def ray_mesh_hit(mesh: Mesh, origin: np.ndarray, direction: np.ndarray) -> np.ndarray | None:
    """The first point where the ray meets the mesh (same frame as the mesh), or None."""
    import trimesh

    d = np.asarray(direction, float)
    n = np.linalg.norm(d)
    if not np.isfinite(n) or n == 0:
        raise InputError(f"ray direction: expected a non-zero vector, got {direction!r}")
    tm = trimesh.Trimesh(mesh.vertices_m, mesh.faces, process=False)
    locs, _, _ = tm.ray.intersects_location(np.asarray(origin, float)[None], (d / n)[None], multiple_hits=True)
    if len(locs) == 0:
        return None
    dist = (locs - np.asarray(origin, float)) @ (d / n)
    locs, dist = locs[dist > 0], dist[dist > 0]
    return None if len(locs) == 0 else locs[int(np.argmin(dist))]


@dataclass
class KeyframePixel:
    keyframe: int  # position in the result's keyframe list
    u: int
    v: int


def project_to_keyframes(
    point_ref: np.ndarray,
    poses_T_reference_keyframe: list[np.ndarray],
    intrinsics: CameraIntrinsics,
    depths_m: list[np.ndarray | None],
    *,
    visibility_tol_m: float = 0.01,
) -> list[KeyframePixel]:
    """Pixels (centres) where ``point_ref`` appears in each keyframe it is visible in.

    A keyframe sees the point when it projects inside the image, in front of
    the camera, and (where the keyframe's depth is known) not behind the
    surface by more than ``visibility_tol_m``.
    """
    out = []
    for k, T in enumerate(poses_T_reference_keyframe):
        p = apply(invert_rigid(np.asarray(T, float)), np.asarray(point_ref, float)[None])[0]
        if p[2] <= 0:
            continue
        u, v = intrinsics.project(p[None])[0]
        ui, vi = int(round(u)), int(round(v))
        if not (0 <= ui < intrinsics.width and 0 <= vi < intrinsics.height):
            continue
        depth = depths_m[k] if k < len(depths_m) else None
        if depth is not None:
            z = float(depth[vi, ui])
            if z > 0 and p[2] - z > visibility_tol_m:
                continue
        out.append(KeyframePixel(k, ui, vi))
    return out


def pixel_from_ray_on_plane(
    origin_cam: np.ndarray, direction_cam: np.ndarray, plane_z_m: float, intrinsics: CameraIntrinsics
) -> tuple[int, int] | None:
    """Where a ray (camera frame) crosses the image plane drawn at depth ``plane_z_m``, as a pixel."""
    o, d = np.asarray(origin_cam, float), np.asarray(direction_cam, float)
    if abs(d[2]) < 1e-12:
        return None
    t = (plane_z_m - o[2]) / d[2]
    if t <= 0:
        return None
    u, v = intrinsics.project((o + t * d)[None])[0]
    ui, vi = int(round(u)), int(round(v))
    if 0 <= ui < intrinsics.width and 0 <= vi < intrinsics.height:
        return ui, vi
    return None


#: a region grown from a tap never crosses a depth step larger than this between neighbouring pixels (the
#: surface's own edge: a wall, the limb's silhouette); at 45 cm a D435 pixel is ≈ 0.7 mm wide
DEPTH_STEP_M = 0.003
#: the region grown from a tap stays within this many pixels of it, or half the wound's equivalent diameter
MIN_RADIUS_PX = 25


@dataclass
class RegionEdit:
    """What a tap does to one keyframe's mask: the edited mask, the pixels added or removed, and why nothing
    changed (``reason``) when ``region`` is empty."""

    mask: np.ndarray
    region: np.ndarray
    reason: str = ""

    @property
    def changed(self) -> bool:
        return bool(self.region.any())


def _gaussian(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mu = samples.mean(axis=0)
    cov = np.cov(samples.T) if len(samples) > 3 else np.zeros((3, 3))
    cov = cov + np.eye(3) * 4.0  # a floor of 2 Lab units a channel: flat synthetic colours and JPEG noise
    return mu, np.linalg.inv(cov)


def _mahalanobis(lab: np.ndarray, model: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    mu, icov = model
    d = lab - mu
    return np.einsum("...i,ij,...j->...", d, icov, d)


def depth_edges(depth_m: np.ndarray | None, step_m: float = DEPTH_STEP_M) -> np.ndarray | None:
    """Pixels beside a depth step larger than ``step_m`` to a 4-neighbour (both sides marked); unknown depth
    (0) is no edge.  None without depth."""
    if depth_m is None:
        return None
    z = np.asarray(depth_m, np.float64)
    ok = z > 0
    edge = np.zeros(z.shape, bool)
    dx = (np.abs(np.diff(z, axis=1)) > step_m) & ok[:, 1:] & ok[:, :-1]
    dy = (np.abs(np.diff(z, axis=0)) > step_m) & ok[1:, :] & ok[:-1, :]
    edge[:, 1:] |= dx
    edge[:, :-1] |= dx
    edge[1:, :] |= dy
    edge[:-1, :] |= dy
    return edge


def _component(candidate: np.ndarray, u: int, v: int) -> np.ndarray:
    import cv2

    if not candidate[v, u]:
        return np.zeros_like(candidate)
    _, lab = cv2.connectedComponents(candidate.astype(np.uint8), connectivity=4)
    return lab == lab[v, u]


def _check_tap(fn: str, mask: np.ndarray, rgb: np.ndarray, u: int, v: int, mode: str) -> tuple[int, int]:
    """The checks every tap edit makes of its inputs; the mask's (height, width)."""
    if mask.dtype != bool or mask.ndim != 2:
        raise InputError(f"{fn}: expected a boolean H×W mask, got {mask.dtype} {mask.shape}")
    if rgb.shape[:2] != mask.shape:
        raise InputError(f"{fn}: image {rgb.shape[:2]} and mask {mask.shape} differ in size")
    h, w = mask.shape
    if not (0 <= u < w and 0 <= v < h):
        raise InputError(f"{fn}: pixel ({u}, {v}) outside the {w}x{h} image")
    if mode not in ("add", "remove"):
        raise InputError(f"{fn}: mode must be 'add' or 'remove', got {mode!r}")
    return h, w


def grow_region(
    mask: np.ndarray,
    rgb: np.ndarray,
    u: int,
    v: int,
    mode: EditMode,
    *,
    depth_m: np.ndarray | None = None,
    radius_px: int | None = None,
) -> RegionEdit:
    """Add or remove the region grown from a tap at pixel (u, v), stopping at the wound's colour and geometry
    edge.

    The wound's colour is learnt from the mask itself and the skin's from a ring just outside it (Gaussians in
    CIELAB); a pixel is *wound-like* when it is closer (Mahalanobis) to the wound's.  ``add``: the wound-like
    pixels outside the mask connected to the tap, next to the outline (an added region never makes a second
    piece); a tap on skin adds nothing and says so.  ``remove``: the pixels of the mask connected to the tap
    that look like the tapped one (skin-like or wound-like), not the whole piece of mask it lands in.  Either
    way the region never crosses a depth step (:func:`depth_edges`) and stays within ``radius_px`` of the tap
    (default: half the wound's equivalent diameter, at least :data:`MIN_RADIUS_PX`).  Without a wound in the
    mask there is no colour to learn: ``add`` falls back to :func:`edit_mask`'s bounded flood fill.
    """
    import cv2

    mask = np.asarray(mask)
    h, w = _check_tap("grow_region", mask, rgb, u, v, mode)
    none = np.zeros_like(mask)
    if mode == "add" and mask[v, u]:
        return RegionEdit(mask.copy(), none, "that is already wound bed")
    if mode == "remove" and not mask[v, u]:
        return RegionEdit(mask.copy(), none, "nothing to remove there (the tap is outside the outline)")
    area = int(mask.sum())
    if area < 20:
        if mode == "remove":
            return RegionEdit(mask.copy(), none, "the outline there is too small to take a region from")
        out = edit_mask(mask, rgb, u, v, "add", radius_px=radius_px or MIN_RADIUS_PX)
        return RegionEdit(out, out & ~mask)
    eq_d = 2.0 * np.sqrt(area / np.pi)
    r = int(radius_px or max(MIN_RADIUS_PX, round(0.5 * eq_d)))
    disk = np.zeros((h, w), np.uint8)
    cv2.circle(disk, (u, v), r, 1, -1)
    near = disk.astype(bool)
    ring_r = max(3, int(round(0.25 * eq_d)))
    ring = (
        cv2.dilate(
            mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * ring_r + 1, 2 * ring_r + 1))
        )
        > 0
    )
    ring &= ~mask
    lab = lab8(rgb)
    wound_model = _gaussian(lab[mask])
    if ring.sum() < 20:
        return RegionEdit(mask.copy(), none, "there is no skin around the outline to tell the wound's edge by")
    skin_model = _gaussian(lab[ring])
    wound_like = _mahalanobis(lab, wound_model) < _mahalanobis(lab, skin_model)
    edges = depth_edges(depth_m)
    free = near if edges is None else near & ~edges
    if mode == "add":
        if not wound_like[v, u]:
            return RegionEdit(
                mask.copy(),
                none,
                "that looks like the skin around the wound, not wound bed (tap inside the missed part of the wound)",
            )
        region = _component(wound_like & ~mask & free, u, v)
        touch = cv2.dilate(region.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        if not (touch & mask).any():
            return RegionEdit(
                mask.copy(),
                none,
                "that part is not next to the outline (an added region must join the wound, not make a second piece)",
            )
        return RegionEdit(mask | region, region)
    same = wound_like if wound_like[v, u] else ~wound_like
    region = _component(mask & same & free, u, v)
    return RegionEdit(mask & ~region, region)


def edit_mask(
    mask: np.ndarray,
    rgb: np.ndarray,
    u: int,
    v: int,
    mode: EditMode,
    *,
    radius_px: int = 25,
    colour_tolerance: int = 18,
) -> np.ndarray:
    """A copy of ``mask`` with a region added or removed at pixel (u, v).

    ``remove``: the connected part of the mask under the tap is removed; a tap
    outside the mask removes nothing.  ``add``: the pixels of similar colour
    connected to the tap (a flood fill with ``colour_tolerance`` per channel),
    kept within ``radius_px`` of it, are added — a missed patch of wound bed
    grows to its colour edge but never floods the whole image.
    """
    import cv2

    h, w = _check_tap("edit_mask", mask, rgb, u, v, mode)
    out = mask.copy()
    if mode == "remove":
        if not mask[v, u]:
            return out
        _, lab = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
        out[lab == lab[v, u]] = False
        return out
    disk = np.zeros((h, w), np.uint8)
    cv2.circle(disk, (u, v), radius_px, 1, -1)
    ff = np.zeros((h + 2, w + 2), np.uint8)
    ff[1:-1, 1:-1] = 1 - disk  # flood fill never crosses a non-zero mask pixel
    img = np.ascontiguousarray(rgb)
    tol = (colour_tolerance,) * 3
    cv2.floodFill(img.copy(), ff, (u, v), (0, 0, 0), tol, tol, cv2.FLOODFILL_MASK_ONLY | (2 << 8) | 8)
    region = ff[1:-1, 1:-1] == 2
    region[v, u] = True
    out |= region
    return out


def wound_crop(mask: np.ndarray | None, *, margin: float = 0.6, min_px: int = 96) -> tuple[int, int, int, int] | None:
    """A box ``(u0, v0, u1, v1)`` (end-exclusive pixel columns/rows) around the wound in ``mask``, for tapping
    a small wound zoomed in.

    The mask's bounding box grows by ``margin`` of its size on every side, is at
    least ``min_px`` wide, keeps the image's aspect ratio (so the zoomed image
    fills the view as the whole one does) and lies inside the image.  None when
    the mask holds no wound, or the box would be the whole image anyway.
    """
    if mask is None or not np.asarray(mask).any():
        return None
    m = np.asarray(mask, bool)
    H, W = m.shape
    vs, us = np.nonzero(m)
    bu, bv = us.max() - us.min() + 1, vs.max() - vs.min() + 1
    cu, cv = (us.min() + us.max() + 1) / 2, (vs.min() + vs.max() + 1) / 2  # centre, in pixel-edge coordinates
    w = max(bu * (1 + 2 * margin), bv * (1 + 2 * margin) * W / H, float(min_px))
    if w >= W:
        return None
    h = w * H / W
    w, h = int(round(w)), max(1, int(round(h)))
    u0 = int(np.clip(round(cu - w / 2), 0, W - w))
    v0 = int(np.clip(round(cv - h / 2), 0, H - h))
    return u0, v0, u0 + w, v0 + h


def crop_on_plane(
    box: tuple[int, int, int, int], intrinsics: CameraIntrinsics, plane_z_m: float
) -> tuple[np.ndarray, float, float]:
    """(centre (3,) in the camera frame, width m, height m) of the pixels ``box`` on the image drawn at depth
    ``plane_z_m``: pixel centres u0 … u1−1 cover u0−½ … u1−½, so a ray through the drawn crop meets the
    plane at the full-frame pixel it shows (:func:`pixel_from_ray_on_plane` needs no change for a zoom)."""
    u0, v0, u1, v1 = box
    K, d = intrinsics, plane_z_m
    centre = np.array([((u0 + u1 - 1) / 2 - K.cx) / K.fx * d, ((v0 + v1 - 1) / 2 - K.cy) / K.fy * d, d])
    return centre, (u1 - u0) / K.fx * d, (v1 - v0) / K.fy * d


#: a correction that changes the area by more than this fraction asks for confirmation before it is applied
CONFIRM_AREA_CHANGE = 0.25


def edited_verdict(new, parent, operator: str, *, keys: tuple[str, ...] | None = None) -> None:
    """Make ``new`` (the :class:`~woundview.types.Quality` of the re-measured, edited outline, with every rule
    evaluated again on it) the verdict of an edited outline, in place.

    An edit never improves a verdict by itself: each number is at least as doubtful as it was in ``parent``
    (the version the edit was made on), with the parent's reasons; and the verdict says the outline was edited
    and by whom (a reason on every outline number, which leaves an ``ok`` number ``ok``).  ``keys``: the numbers
    the outline decides (default: all but the deepest point)."""
    from ..types import MEASUREMENT_KEYS

    outline = keys or tuple(k for k in MEASUREMENT_KEYS if k != "max_depth_mm")
    for k in MEASUREMENT_KEYS:
        pq = parent.by_measure.get(k)
        if pq is None or pq.status == "ok":
            continue
        if _ORDER[new.status_of(k)] < _ORDER[pq.status]:
            for reason in pq.reasons or ["as before the edit"]:
                new.downgrade(pq.status, reason, keys=(k,))
    if parent.status != "ok" and _ORDER[new.status] < _ORDER[parent.status]:  # an overall-only reason
        for reason in parent.reasons:
            new.downgrade(parent.status, reason, keys=outline)
    new.downgrade("ok", f"outline edited by {operator}", keys=outline)


_ORDER = {s: i for i, s in enumerate(QUALITY_STATUSES)}


def rescore_edge_band(
    quality,
    segmentation: dict[int, dict],
    masks: dict[int, np.ndarray],
    probability: dict[int, np.ndarray | None],
    *,
    limit: float,
    threshold: float | None = None,
) -> dict[int, dict]:
    """The model's edge-band rule evaluated again on edited masks, in place on ``quality``.

    ``segmentation``: the model's confidence of the keyframes not edited (as the pipeline kept it);
    ``probability``: the model's wound probability of each edited keyframe (None: unknown — that keyframe's
    band is left out, and :func:`edited_verdict` keeps the parent's doubt).  → the confidence of every keyframe
    after the edit (for ``measurements.json``)."""
    from ..pipeline.measure import _segmentation_quality, segmentation_confidence

    conf = {int(i): dict(c) for i, c in segmentation.items()}
    for i, p in probability.items():
        if p is not None and i in masks:
            conf[int(i)] = segmentation_confidence(np.asarray(masks[i], bool), p, threshold=threshold)
    _segmentation_quality(quality, conf, {int(i): np.asarray(m, bool) for i, m in masks.items()}, limit)
    return conf
