"""Corrections by touch, as plain geometry: where a tap lands, and how it changes a wound mask.

A tap on the mesh is a ray (viser gives origin and direction, not a hit):
:func:`ray_mesh_hit` intersects it with the mesh on the server.  The hit is
projected into each keyframe (:func:`project_to_keyframes`) and each mask is
edited at that pixel with :func:`edit_mask`; the pipeline then re-runs only
label transfer and measurement on the edited masks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..errors import InputError
from ..types import CameraIntrinsics, Mesh, apply, invert_rigid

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


def project_to_keyframes(point_ref: np.ndarray, poses_T_reference_keyframe: list[np.ndarray],
                         intrinsics: CameraIntrinsics, depths_m: list[np.ndarray | None], *,
                         visibility_tol_m: float = 0.01) -> list[KeyframePixel]:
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


def pixel_from_ray_on_plane(origin_cam: np.ndarray, direction_cam: np.ndarray, plane_z_m: float,
                            intrinsics: CameraIntrinsics) -> tuple[int, int] | None:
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


def edit_mask(mask: np.ndarray, rgb: np.ndarray, u: int, v: int, mode: EditMode, *, radius_px: int = 25,
              colour_tolerance: int = 18) -> np.ndarray:
    """A copy of ``mask`` with a region added or removed at pixel (u, v).

    ``remove``: the connected part of the mask under the tap is removed; a tap
    outside the mask removes nothing.  ``add``: the pixels of similar colour
    connected to the tap (a flood fill with ``colour_tolerance`` per channel),
    kept within ``radius_px`` of it, are added — a missed patch of wound bed
    grows to its colour edge but never floods the whole image.
    """
    import cv2

    if mask.dtype != bool or mask.ndim != 2:
        raise InputError(f"edit_mask: expected a boolean H×W mask, got {mask.dtype} {mask.shape}")
    if rgb.shape[:2] != mask.shape:
        raise InputError(f"edit_mask: image {rgb.shape[:2]} and mask {mask.shape} differ in size")
    h, w = mask.shape
    if not (0 <= u < w and 0 <= v < h):
        raise InputError(f"edit_mask: pixel ({u}, {v}) outside the {w}x{h} image")
    if mode not in ("add", "remove"):
        raise InputError(f"edit_mask: mode must be 'add' or 'remove', got {mode!r}")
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


def crop_on_plane(box: tuple[int, int, int, int], intrinsics: CameraIntrinsics,
                  plane_z_m: float) -> tuple[np.ndarray, float, float]:
    """(centre (3,) in the camera frame, width m, height m) of the pixels ``box`` on the image drawn at depth
    ``plane_z_m``: pixel centres u0 … u1−1 cover u0−½ … u1−½, so a ray through the drawn crop meets the
    plane at the full-frame pixel it shows (:func:`pixel_from_ray_on_plane` needs no change for a zoom)."""
    u0, v0, u1, v1 = box
    K, d = intrinsics, plane_z_m
    centre = np.array([((u0 + u1 - 1) / 2 - K.cx) / K.fx * d, ((v0 + v1 - 1) / 2 - K.cy) / K.fy * d, d])
    return centre, (u1 - u0) / K.fx * d, (v1 - v0) / K.fy * d
