"""What every mesher shares: the result, the input check, the point spacing, colours and face orientation,
the points' principal frame and their footprint on it, and the conversion from Open3D."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, ReconstructionError
from ..planefit import fitted_plane
from ..types import Mesh


@dataclass
class MeshResult:
    mesh: Mesh
    method: str
    fit_residual_m: float | None = None  # B-spline: RMS residual of the inlier points
    info: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- helpers


def check_points(points: np.ndarray, colors: np.ndarray | None, min_points: int = 20) -> tuple[np.ndarray, np.ndarray]:
    P = np.asarray(points, float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise InputError(f"mesh_points: expected points of shape (N, 3), got {P.shape}")
    if len(P) < min_points:
        raise ReconstructionError(f"meshing: {len(P)} points, need at least {min_points}")
    if not np.all(np.isfinite(P)):
        raise InputError("mesh_points: points contain NaN or infinity")
    if colors is None:
        C = np.full((len(P), 3), 200, np.uint8)
    else:
        C = np.asarray(colors)
        if C.shape != P.shape:
            raise InputError(f"mesh_points: colours must be (N, 3) like the points {P.shape}, got {C.shape}")
        C = C.astype(np.uint8)
    return P, C


def spacing(P: np.ndarray) -> float:
    from scipy.spatial import cKDTree

    sample = P[:: max(1, len(P) // 5000)]
    d, _ = cKDTree(P).query(sample, k=2)
    return float(np.median(d[:, 1]))


def colours_from_nearest(vertices: np.ndarray, P: np.ndarray, C: np.ndarray, k: int = 1) -> np.ndarray:
    from scipy.spatial import cKDTree

    if len(vertices) == 0:
        return np.zeros((0, 3), np.uint8)
    k = min(k, len(P))
    _, idx = cKDTree(P).query(vertices, k=k, workers=-1)
    idx = idx.reshape(len(vertices), -1)
    return np.clip(C[idx].astype(float).mean(axis=1).round(), 0, 255).astype(np.uint8)


def orient_towards(vertices: np.ndarray, faces: np.ndarray, camera_m: np.ndarray) -> np.ndarray:
    """Flip faces whose normal points away from the camera (per face; the camera sees an open surface)."""
    if len(faces) == 0:
        return faces
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    away = np.einsum("ij,ij->i", n, camera_m - tri.mean(axis=1)) < 0
    out = faces.copy()
    out[away] = out[away][:, [0, 2, 1]]
    return out


def o3d_cloud(P: np.ndarray, C: np.ndarray, camera_m: np.ndarray, knn: int = 30):
    from .._o3d import open3d

    o3d = open3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    pc.colors = o3d.utility.Vector3dVector(C.astype(float) / 255.0)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn))
    pc.orient_normals_towards_camera_location(np.asarray(camera_m, float))
    return pc


def from_o3d(tm, P: np.ndarray, C: np.ndarray) -> Mesh:
    V = np.asarray(tm.vertices, float)
    F = np.asarray(tm.triangles, np.int64).reshape(-1, 3)
    if len(V) == 0 or len(F) == 0:
        raise ReconstructionError("meshing produced an empty mesh")
    return Mesh(V, F, colours_from_nearest(V, P, C))


def principal_frame(P: np.ndarray, camera_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(origin, axes rows e1, e2, e3) of the plane through P: e1 its principal axis, e3 its normal toward the camera."""
    c, (e1, _, e3) = fitted_plane(P, camera_m, stride=max(1, len(P) // 20000))
    e2 = np.cross(e3, e1)
    return c, np.stack([e1, e2, e3])


def footprint(u: np.ndarray, v: np.ndarray, cell: float):
    from scipy import ndimage

    u0, v0 = u.min(), v.min()
    iu = ((u - u0) / cell).astype(int)
    iv = ((v - v0) / cell).astype(int)
    occ = np.zeros((iu.max() + 1, iv.max() + 1), bool)
    occ[iu, iv] = True
    occ = ndimage.binary_closing(np.pad(occ, 1), structure=np.ones((3, 3)))[1:-1, 1:-1] | occ
    occ = ndimage.binary_fill_holes(occ)
    lab, n = ndimage.label(occ)
    if n > 1:
        sizes = ndimage.sum(occ, lab, range(1, n + 1))
        occ = lab == (1 + int(np.argmax(sizes)))
    return occ, u0, v0


def grid_faces(inside: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertex ids (−1 outside) and two triangles per grid quad whose four nodes are inside."""
    ids = -np.ones(inside.shape, np.int64)
    ids[inside] = np.arange(int(inside.sum()))
    a, b = ids[:-1, :-1], ids[1:, :-1]
    c, d = ids[1:, 1:], ids[:-1, 1:]
    q = (a >= 0) & (b >= 0) & (c >= 0) & (d >= 0)
    f1 = np.stack([a[q], b[q], c[q]], axis=1)
    f2 = np.stack([a[q], c[q], d[q]], axis=1)
    return ids, np.concatenate([f1, f2])
