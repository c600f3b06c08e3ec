"""Analytic wound shapes for the measurement tests: meshes whose measurements are known in closed form.

Every shape is built in a local frame (x, y on the skin, z the outward normal, the wound centred at the
origin) and can be moved to any pose in front of the camera.  The wound's edge is *conforming*: a ring
of vertices lies exactly on it, so the labelled faces are exactly the wound's triangulation and the
measurement errors are those of the measurement, not of the labelling.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay

from woundview.types import CameraIntrinsics, Mesh


@dataclass
class Shape:
    mesh: Mesh
    face_labels: np.ndarray
    head_camera: np.ndarray  # the local +x axis in the camera frame
    T_camera_local: np.ndarray


def _rings(radii, spacing, with_centre=False):
    pts = [np.zeros((1, 2))] if with_centre else []
    for r in radii:
        n = max(int(np.ceil(2 * np.pi * r / spacing)), 8)
        a = np.arange(n) * 2 * np.pi / n + (0.37 * r / spacing)  # stagger rings
        pts.append(np.stack([r * np.cos(a), r * np.sin(a)], 1))
    return np.concatenate(pts)


def polar_disk_mesh(R: float, R_out: float, spacing: float, *, edge_points: int | None = None):
    """2D vertices and triangles of a disk of radius R_out with a conforming ring at radius R.

    Returns (points (N, 2), faces (F, 3), inside (F,) bool).
    """
    n_in = max(int(np.ceil(R / spacing)), 2)
    inner_r = R * np.arange(1, n_in) / n_in
    m = edge_points or max(int(np.ceil(2 * np.pi * R / spacing)), 16)
    ring = np.stack([R * np.cos(np.arange(m) * 2 * np.pi / m), R * np.sin(np.arange(m) * 2 * np.pi / m)], 1)
    inner = _rings(inner_r, spacing, with_centre=True)
    n_out = max(int(np.ceil((R_out - R) / spacing)), 1)
    outer = _rings(R + (R_out - R) * np.arange(1, n_out + 1) / n_out, spacing)
    # inside: Delaunay of the inner points and the ring (its hull is the ring polygon)
    pin = np.concatenate([inner, ring])
    tin = Delaunay(pin).simplices
    # outside: Delaunay of ring + outer, minus the triangles of the hole (all three vertices on the ring)
    pout = np.concatenate([ring, outer])
    tout = Delaunay(pout).simplices
    tout = tout[~(tout < m).all(axis=1)]
    n_inner = len(inner)
    # global index: inner points, ring, outer points
    tin_g = tin.copy()
    tout_g = np.where(tout < m, tout + n_inner, tout - m + n_inner + m)
    pts = np.concatenate([inner, ring, outer])
    faces = np.concatenate([tin_g, tout_g])
    inside = np.concatenate([np.ones(len(tin_g), bool), np.zeros(len(tout_g), bool)])
    return pts, faces, inside


def random_rotation(rng) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def facing_pose(rng=None, distance: float = 0.3, max_tilt_deg: float = 60.0) -> np.ndarray:
    """T_camera_local: the local frame at ``distance`` in front of the camera, its +z toward the camera."""
    T = np.eye(4)
    base = np.diag([1.0, -1.0, -1.0])  # local +z → camera −Z (toward the camera)
    if rng is None:
        T[:3, :3] = base
    else:
        tilt = np.deg2rad(rng.uniform(0, max_tilt_deg))
        axis_a = rng.uniform(0, 2 * np.pi)
        spin = rng.uniform(0, 2 * np.pi)
        Rz = np.array([[np.cos(spin), -np.sin(spin), 0], [np.sin(spin), np.cos(spin), 0], [0, 0, 1]])
        ax = np.array([np.cos(axis_a), np.sin(axis_a), 0.0])
        K = np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]])
        Rt = np.eye(3) + np.sin(tilt) * K + (1 - np.cos(tilt)) * K @ K
        T[:3, :3] = base @ Rt @ Rz
    T[:3, 3] = [
        0.0 if rng is None else rng.uniform(-0.03, 0.03),
        0.0 if rng is None else rng.uniform(-0.03, 0.03),
        distance,
    ]
    return T


def _finish(p3_local, faces, inside, T) -> Shape:
    V = p3_local @ T[:3, :3].T + T[:3, 3]
    return Shape(Mesh(V, faces), inside, T[:3, 0].copy(), T)


def flat_ellipse(
    a: float, b: float, *, spacing: float = 0.0008, margin: float = 0.012, T=None, edge_points: int | None = None
) -> Shape:
    """A flat ellipse (semi-axes a along x, b along y) on flat skin."""
    R = 1.0
    s = spacing / max(a, b)
    pts, faces, inside = polar_disk_mesh(R, R + margin / min(a, b), s, edge_points=edge_points)
    p3 = np.column_stack([pts[:, 0] * a, pts[:, 1] * b, np.zeros(len(pts))])
    return _finish(p3, faces, inside, facing_pose() if T is None else T)


def spherical_cap(R: float, depth: float, *, spacing: float = 0.0006, margin: float = 0.012, T=None) -> Shape:
    """A spherical-cap depression of rim radius R and depth h in flat skin."""
    pts, faces, inside = polar_disk_mesh(R, R + margin, spacing)
    Rs = (R**2 + depth**2) / (2 * depth)
    rho2 = np.sum(pts**2, axis=1)
    z = np.where(rho2 < R**2 - 1e-15, -(np.sqrt(np.maximum(Rs**2 - rho2, 0)) - np.sqrt(Rs**2 - R**2)), 0.0)
    p3 = np.column_stack([pts, z])
    return _finish(p3, faces, inside, facing_pose() if T is None else T)


def bowl_on_cylinder(
    R: float, depth: float, Rc: float, *, spacing: float = 0.0006, margin: float = 0.012, T=None
) -> Shape:
    """A paraboloid bowl (radial depth h(1 − ρ²/R²)) on a cylinder of radius Rc whose axis is local y.

    In the unrolled coordinates (s = Rc·φ around the limb, y along it) the wound is the disk ρ < R.
    """
    pts, faces, inside = polar_disk_mesh(R, R + margin, spacing)
    s, y = pts[:, 0], pts[:, 1]
    rho2 = s**2 + y**2
    d = np.where(rho2 < R**2, depth * (1 - rho2 / R**2), 0.0)
    phi = s / Rc
    r = Rc - d
    p3 = np.column_stack([r * np.sin(phi), y, r * np.cos(phi) - Rc])
    return _finish(p3, faces, inside, facing_pose() if T is None else T)


def ellipse_perimeter(a: float, b: float) -> float:
    """Ramanujan's second approximation (relative error < 1e-9 for a/b < 3)."""
    h = ((a - b) / (a + b)) ** 2
    return np.pi * (a + b) * (1 + 3 * h / (10 + np.sqrt(4 - 3 * h)))


def grid_mesh(half: float, spacing: float, *, T=None, jitter: float = 0.0, rng=None):
    """A flat, non-conforming triangulated grid (square, side 2·half) → (Mesh, local 2D vertices, T)."""
    n = int(np.ceil(2 * half / spacing)) + 1
    g = np.linspace(-half, half, n)
    X, Y = np.meshgrid(g, g)
    P = np.column_stack([X.ravel(), Y.ravel()])
    if jitter and rng is not None:
        P = P + rng.uniform(-jitter, jitter, P.shape) * spacing
    faces = Delaunay(P).simplices
    T = facing_pose() if T is None else T
    p3 = np.column_stack([P, np.zeros(len(P))])
    V = p3 @ T[:3, :3].T + T[:3, 3]
    return Mesh(V, faces), P, T


def noisy(sh: Shape, sigma: float, seed: int) -> Shape:
    """The shape with N(0, sigma²) displacements along its skin normal (the local z axis) on every vertex."""
    rng = np.random.default_rng(seed)
    n = sh.T_camera_local[:3, 2]
    V = sh.mesh.vertices_m + rng.normal(0.0, sigma, len(sh.mesh.vertices_m))[:, None] * n
    return Shape(Mesh(V, sh.mesh.faces), sh.face_labels, sh.head_camera, sh.T_camera_local)


# -- a thin ellipse on a plane, seen by analytic keyframes (the tips' tests: transfer and the box's ends) ----------
THIN_K = CameraIntrinsics(320, 240, 600.0, 600.0, 159.5, 119.5)  # 0.5 mm pixels at 0.3 m
THIN_DIST = 0.3  # the plane's distance from the reference camera (m)
THIN_A_HALF, THIN_B_HALF = 0.008, 0.002  # a 16 × 4 mm ellipse: tip radius b²/a = 0.5 mm
THIN_THETA = 0.3  # the long axis's angle to the image's x axis


def thin_ellipse_inside(x, y):
    c, s = np.cos(THIN_THETA), np.sin(THIN_THETA)
    u, v = c * x + s * y, -s * x + c * y
    return (u / THIN_A_HALF) ** 2 + (v / THIN_B_HALF) ** 2 < 1.0


def look_at_plane(eye):
    """T_reference_keyframe of a camera at ``eye`` looking at the plane's point on the reference axis."""
    z = np.array([0.0, 0.0, THIN_DIST]) - eye
    z /= np.linalg.norm(z)
    x = np.cross([0.0, -1.0, 0.0], z)
    x = -x / np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = eye
    return T


def thin_ellipse_view(T, index):
    """The keyframe at pose ``T``: its exact depth of the plane z = THIN_DIST and the ellipse's mask."""
    from woundview.transfer import KeyframeView

    K = THIN_K
    vv, uu = np.mgrid[0 : K.height, 0 : K.width]
    rays = np.stack([(uu - K.cx) / K.fx, (vv - K.cy) / K.fy, np.ones_like(uu, float)], -1) @ T[:3, :3].T
    s = (THIN_DIST - T[2, 3]) / rays[..., 2]
    P = T[:3, 3] + s[..., None] * rays
    return KeyframeView(index, s.astype(np.float32), thin_ellipse_inside(P[..., 0], P[..., 1]), T)


DEPTH_M = 0.40


def bowl_z(x, y):
    """An 8 mm deep Gaussian bowl (away from the camera) in a plane 0.4 m in front of it."""
    return DEPTH_M + 0.008 * np.exp(-((np.hypot(x, y) / 0.012) ** 2))


def bowl_cloud(n=40_000, noise_m=0.0003, outliers=0.02, seed=0, radius=0.03):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-radius, radius, (int(n * 1.3), 2))
    xy = xy[np.hypot(*xy.T) < radius][:n]
    P = np.c_[xy, bowl_z(*xy.T)] + rng.normal(0, noise_m, (len(xy), 3))
    bad = rng.random(len(P)) < outliers
    P[bad, 2] += rng.choice([-1, 1], bad.sum()) * rng.uniform(0.004, 0.015, bad.sum())
    colors = np.clip(rng.normal(150, 20, (len(P), 3)), 0, 255).astype(np.uint8)
    return P, colors, bad
