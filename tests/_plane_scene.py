"""A flat skin with a disk wound seen from a few poses, rendered analytically (depth and mask per keyframe).

Shared by the label-transfer, measurement-pipeline and determinism tests.
"""

from __future__ import annotations

import json

import numpy as np
from _measure_shapes import grid_mesh

from woundview.transfer import KeyframeView
from woundview.types import CameraIntrinsics

K = CameraIntrinsics(320, 240, 300.0, 300.0, 159.5, 119.5)
DIST = 0.3  # the skin plane z = DIST in the reference camera frame, facing it
R_WOUND = 0.015


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """T_reference_camera of a camera at ``eye`` looking at ``target`` (image up ≈ reference −Y)."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross([0.0, -1.0, 0.0], z)
    x = -x / np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1)
    T[:3, 3] = eye
    return T


def render_plane_view(
    T_ref_cam: np.ndarray, index: int, *, radius=R_WOUND, centre=(0.0, 0.0), mask_dilate_m: float = 0.0, intr=K
) -> KeyframeView:
    """Depth of the plane z = DIST and the mask of the disk (centre, radius) on it, as seen from a pose."""
    vv, uu = np.mgrid[0 : intr.height, 0 : intr.width]
    rays_cam = np.stack([(uu - intr.cx) / intr.fx, (vv - intr.cy) / intr.fy, np.ones_like(uu, float)], -1)
    R, t = T_ref_cam[:3, :3], T_ref_cam[:3, 3]
    rays = rays_cam @ R.T
    s = (DIST - t[2]) / rays[..., 2]  # ray parameter to the plane
    P = t + s[..., None] * rays
    depth = (s * 1.0).astype(np.float32)  # z in the camera frame equals s for rays with z-component 1
    inside = np.hypot(P[..., 0] - centre[0], P[..., 1] - centre[1]) < radius + mask_dilate_m
    return KeyframeView(index, depth, inside, T_ref_cam, name=f"{index:06d}")


def sweep(n=4, **kw):
    eyes = [np.array([0.0, 0.0, 0.0])] + [
        np.array([0.08 * np.cos(a), 0.08 * np.sin(a), 0.02]) for a in np.linspace(0, 2 * np.pi, n - 1, endpoint=False)
    ]
    return [render_plane_view(look_at(e, np.array([0.0, 0.0, DIST])), i, **kw) for i, e in enumerate(eyes)]


def skin_mesh(spacing=0.001, jitter=0.0, seed=0):
    T = np.eye(4)
    T[:3, 3] = [0, 0, DIST]  # local z = camera z: +z away from the camera; the measurement orients by itself
    return grid_mesh(0.035, spacing, T=T, jitter=jitter, rng=np.random.default_rng(seed))


def measure_plane_scene() -> dict:
    """The plane scene through transfer and measurement, as plain JSON (what the determinism tests compare)."""
    from woundview.measure import measure_wound
    from woundview.transfer import transfer_labels

    mesh, _, _ = skin_mesh(spacing=0.0015)
    res = transfer_labels(mesh, sweep(), K)
    out = measure_wound(mesh, res.labels, transfer=res)
    d = out.measurements.to_dict()
    d["boundary"] = out.boundary_json()["points"]
    d["vertex_votes"] = res.labels.vertex_votes.round(12).tolist()
    return json.loads(json.dumps(d, default=float))
