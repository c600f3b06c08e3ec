"""Offscreen pictures of a mesh for the report, by ray casting (Open3D's RaycastingScene).

No window or GPU is needed: rays of a pinhole camera are cast against the
mesh, the hit triangle's vertex colours are interpolated with the hit's
barycentric coordinates and shaded by the angle to the camera.  The camera is
the reference camera (OpenCV axes) with a focal length chosen so the mesh fills
the picture; the oblique view first turns the mesh about its centroid.
"""

from __future__ import annotations

import numpy as np

from ..types import Mesh

SKIN = np.array([205, 180, 165], float)


def _rot(ax: float, ay: float) -> np.ndarray:
    cx, sx, cy, sy = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    return Rx @ Ry


def render_mesh(
    mesh: Mesh,
    *,
    width: int = 480,
    height: int = 360,
    tilt_deg: tuple[float, float] = (0.0, 0.0),
    fill: float = 0.9,
    background: tuple[int, int, int] = (255, 255, 255),
) -> np.ndarray:
    """An RGB uint8 (height, width, 3) picture of ``mesh`` seen from the reference camera, optionally tilted."""
    from .._o3d import open3d

    o3d = open3d()
    V = mesh.vertices_m
    c = V.mean(axis=0)
    if any(tilt_deg):
        V = (V - c) @ _rot(np.radians(tilt_deg[0]), np.radians(tilt_deg[1])).T + c
    if np.any(V[:, 2] <= 1e-6):  # keep everything in front of the camera
        V = V + np.array([0.0, 0.0, 1e-3 - V[:, 2].min() + np.ptp(V[:, 2])])
    u, v = V[:, 0] / V[:, 2], V[:, 1] / V[:, 2]
    su, sv = max(np.ptp(u), 1e-9), max(np.ptp(v), 1e-9)
    f = fill * min(width / su, height / sv)
    K = np.array(
        [
            [f, 0, width / 2 - f * (u.min() + u.max()) / 2 - 0.5],
            [0, f, height / 2 - f * (v.min() + v.max()) / 2 - 0.5],
            [0, 0, 1],
        ]
    )
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    rays = scene.create_rays_pinhole(o3d.core.Tensor(K), o3d.core.Tensor(np.eye(4)), width, height)
    hit = scene.cast_rays(rays)
    ids = hit["primitive_ids"].numpy().astype(np.int64)
    uvs = hit["primitive_uvs"].numpy()
    normals = hit["primitive_normals"].numpy()
    dirs = rays.numpy()[..., 3:]
    dirs = dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)
    ok = ids != np.iinfo(np.uint32).max
    img = np.empty((height, width, 3), float)
    img[:] = background
    if ok.any():
        tri = mesh.faces[ids[ok]]
        w1, w2 = uvs[ok][:, 0:1], uvs[ok][:, 1:2]
        if mesh.vertex_colors is not None:
            col = mesh.vertex_colors.astype(float)
            base = (1 - w1 - w2) * col[tri[:, 0]] + w1 * col[tri[:, 1]] + w2 * col[tri[:, 2]]
        else:
            base = np.broadcast_to(SKIN, (len(tri), 3))
        shade = 0.35 + 0.65 * np.abs(np.sum(normals[ok] * dirs[ok], axis=1, keepdims=True))
        img[ok] = base * shade
    return np.clip(img, 0, 255).astype(np.uint8)
