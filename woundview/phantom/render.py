"""Rendering the phantom: the textured surface mesh, a hand-held camera arc, and D435-like frames.

The surface (skin and beds, with sub-millimetre relief) is a height field over
skin coordinates, meshed at 0.3 mm in a zone around the beds and markers and
coarser outside; a sheet lies under it as the background.  Open3D's
``RaycastingScene`` casts one ray per pixel centre; colour is evaluated per
pixel at the hit's skin coordinates (so texture is sharp at any distance),
depth is the hit's camera z with the D435 noise model of :func:`d435_depth`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..protocol import WORKING_DISTANCE_M
from ..types import CameraIntrinsics, Mesh, RGBDFrame
from . import texture as tx
from .shapes import PhantomSpec

log = logging.getLogger(__name__)

__all__ = [
    "d435_intrinsics",
    "hand_held_arc",
    "SurfaceMesh",
    "build_surface",
    "PhantomRenderer",
    "D435_DEPTH_FOCAL_PX",
    "D435_BASELINE_M",
    "D435_SUBPIXEL",
    "depth_sigma_m",
]

# D435 depth noise (Intel's RMS-error model): σ_z = z² · subpixel / (f · b)
D435_DEPTH_FOCAL_PX = 383.0
D435_BASELINE_M = 0.050
D435_SUBPIXEL = 0.08
DEPTH_CORRELATED_FRACTION = 0.5  # of the variance; the rest is white per pixel
DEPTH_CORRELATION_PX = 1.5  # Gaussian σ of the correlated part
DROPOUT_FRACTION = 0.01
MAX_INCIDENCE_DEG = 75.0
LIGHT_DIR_WORLD = np.array([0.25, 0.45, 1.0]) / np.linalg.norm([0.25, 0.45, 1.0])
FINE_SPACING_M = 0.0003


def depth_sigma_m(z_m) -> np.ndarray:
    """The D435's depth noise σ (m) at depth z (m): z²·0.08/(383·0.050) — 0.85 mm at 45 cm."""
    z = np.asarray(z_m, float)
    return z * z * D435_SUBPIXEL / (D435_DEPTH_FOCAL_PX * D435_BASELINE_M)


def d435_intrinsics(width: int = 640, height: int = 480) -> CameraIntrinsics:
    """Colour intrinsics of a D435 at 640×480 (depth is aligned to colour), scaled to the size asked."""
    if width < 16 or height < 16:
        raise InputError(f"phantom image size: expected at least 16x16, got {width}x{height}")
    sx, sy = width / 640.0, height / 480.0
    return CameraIntrinsics(
        int(width), int(height), 615.9 * sx, 615.7 * sy, (318.6 + 0.5) * sx - 0.5, (242.3 + 0.5) * sy - 0.5
    )


# ---------------------------------------------------------------------------------------------------------- camera
def _smooth_jitter(rng: np.random.Generator, t: np.ndarray, amplitude: float, k: int = 3) -> np.ndarray:
    """A smooth random function of t in [0, 1] (a few sinusoids of 1.5–5 cycles), peak about ``amplitude``."""
    out = np.zeros_like(t)
    for _ in range(k):
        f = rng.uniform(1.5, 5.0)
        out += rng.uniform(0.5, 1.0) * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    return amplitude * out / k


def look_at(position: np.ndarray, target: np.ndarray, up_world: np.ndarray, roll_rad: float = 0.0) -> np.ndarray:
    """``T_world_camera`` of a camera at ``position`` looking at ``target`` with image-up ≈ ``up_world``."""
    z = target - position
    z = z / np.linalg.norm(z)
    up = up_world - np.dot(up_world, z) * z
    y = -up / np.linalg.norm(up)  # OpenCV: +Y is image-down
    x = np.cross(y, z)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    x, y = c * x + s * y, -s * x + c * y
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, position
    return T


def hand_held_arc(
    n: int, seed: int = 0, *, max_angle_deg: float = 30.0, distance_m: tuple[float, float] = WORKING_DISTANCE_M
) -> list[np.ndarray]:
    """``T_world_camera`` of ``n`` frames of a hand-held sweep over the wound at the world origin.

    The view direction follows a Lissajous figure (horizontal 1 cycle,
    vertical 1.5 cycles) reaching ±(max − 2)° — frame 0 looks straight
    down the skin normal — sampled evenly along its length (about 218°: 5.6°
    a step for 40 frames, 0.7° for 300), plus smooth hand drift (±1.5° of
    angle, the distance wandering within ``distance_m``, ±3 mm of aim, ±2.5°
    of roll) and a small per-frame tremor.  Image-up stays ≈ world +Y, the head.
    """
    if n < 1:
        raise InputError(f"phantom frames: expected at least 1, got {n}")
    rng = np.random.default_rng([int(seed), 0xA2C])
    amp = np.deg2rad(max_angle_deg - 2.0)
    tt = np.linspace(0.0, 1.0, 20001)
    hh, ww = amp * np.sin(2 * np.pi * tt), amp * np.sin(3 * np.pi * tt)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(hh), np.diff(ww)))])
    t = np.interp(np.linspace(0.0, cum[-1], n) if n > 1 else [0.0], cum, tt)
    h = amp * np.sin(2 * np.pi * t) + _smooth_jitter(rng, t, np.deg2rad(1.5))
    w = amp * np.sin(3 * np.pi * t) + _smooth_jitter(rng, t, np.deg2rad(1.5))
    d_lo, d_hi = distance_m
    mid, half = (d_lo + d_hi) / 2, (d_hi - d_lo) / 2
    dist = mid + 0.6 * half * np.sin(2 * np.pi * (t + rng.uniform())) + _smooth_jitter(rng, t, 0.25 * half)
    roll = _smooth_jitter(rng, t, np.deg2rad(2.5))
    aim = np.stack([_smooth_jitter(rng, t, 0.003), _smooth_jitter(rng, t, 0.003), np.zeros_like(t)], axis=1)
    trem_ang = rng.normal(0.0, np.deg2rad(0.12), size=(n, 3))
    trem_pos = rng.normal(0.0, 0.0003, size=(n, 3))
    poses = []
    for i in range(n):
        hi, wi = h[i] + trem_ang[i, 0], w[i] + trem_ang[i, 1]
        view = np.array([np.tan(hi), np.tan(wi), 1.0])  # horizontal and vertical tilt exactly hi and wi
        view /= np.linalg.norm(view)
        target = aim[i]
        pos = target + dist[i] * view + trem_pos[i]
        poses.append(look_at(pos, target, np.array([0.0, 1.0, 0.0]), roll[i] + trem_ang[i, 2]))
    return poses


# --------------------------------------------------------------------------------------------------------- surface
def _axis_coords(
    lo: float, hi: float, flo: float, fhi: float, h_fine: float, h_max: float = 0.002, growth: float = 1.15
) -> np.ndarray:
    """1-D grid: spacing ``h_fine`` on [flo, fhi], growing geometrically to ``h_max`` out to [lo, hi]."""
    n = max(2, int(np.ceil((fhi - flo) / h_fine)) + 1)
    fine = np.linspace(flo, fhi, n)
    step = (fhi - flo) / (n - 1)

    def grow(start: float, end: float, sign: float) -> list[float]:
        out, x, hs = [], start, step
        while sign * (end - x) > 1e-9:
            hs = min(hs * growth, h_max)
            x = x + sign * hs
            if sign * (x - end) > 0 or sign * (end - x) < 0.3 * hs:
                x = end
            out.append(x)
        return out

    left = grow(flo, lo, -1.0)[::-1]
    right = grow(fhi, hi, 1.0)
    return np.array(left + list(fine) + right)


@dataclass
class SurfaceMesh:
    """The rendered surface: world vertices, faces, skin coordinates and vertex normals of each vertex."""

    vertices: np.ndarray  # (N, 3) world, metres
    faces: np.ndarray  # (M, 3)
    uv: np.ndarray  # (N, 2) skin coordinates
    normals: np.ndarray  # (N, 3)
    relief: np.ndarray  # (N,) the sub-millimetre relief (m) included in the vertices
    lip_s: np.ndarray | None = None  # (N,) for an overhang's lip vertices: normalised radius past its free edge
    # (0 at the edge; NaN for every other vertex); None without an overhang
    n_height_faces: int | None = None  # faces [0, n) are the height field; the rest are the lip

    @property
    def lip_faces(self) -> np.ndarray:
        """True for the faces of an overhang's lip (never part of the wound bed's mask)."""
        out = np.zeros(len(self.faces), bool)
        if self.n_height_faces is not None:
            out[self.n_height_faces :] = True
        return out

    def to_mesh(
        self, colors: np.ndarray | None = None, box_uv: tuple[float, float, float, float] | None = None
    ) -> Mesh:
        """The mesh in the world frame; with ``box_uv`` only the faces inside that skin-coordinate box."""
        faces = self.faces
        if box_uv is not None:
            u0, u1, v0, v1 = box_uv
            inside = (self.uv[:, 0] >= u0) & (self.uv[:, 0] <= u1) & (self.uv[:, 1] >= v0) & (self.uv[:, 1] <= v1)
            faces = faces[inside[faces].all(axis=1)]
        used = np.unique(faces)
        remap = np.full(len(self.vertices), -1, np.int64)
        remap[used] = np.arange(len(used))
        return Mesh(self.vertices[used], remap[faces], None if colors is None else colors[used], frame="world")


def marker_square(spec: PhantomSpec, u, v) -> np.ndarray:
    """True where skin coordinates lie on a marker's paper (its black square and white border)."""
    half = spec.marker_side_m / 2 + spec.marker_border_m
    out = np.zeros(np.shape(u), bool)
    for mu, mv in spec.markers_uv_m:
        out |= (np.abs(np.asarray(u) - mu) <= half) & (np.abs(np.asarray(v) - mv) <= half)
    return out


def build_surface(
    spec: PhantomSpec, noise: tx.Noise, *, markers: bool = True, h_fine: float = FINE_SPACING_M
) -> SurfaceMesh:
    """Mesh the skin patch with its beds as a height field over skin coordinates."""
    skin = spec.skin
    hu, hv = skin.extent()
    fu0, fu1, fv0, fv1 = spec.fine_zone_uv()
    us = _axis_coords(-hu, hu, fu0, fu1, h_fine)
    vs = _axis_coords(-hv, hv, fv0, fv1, h_fine)
    V, U = np.meshgrid(vs, us, indexing="ij")  # (nv, nu)
    u, v = U.ravel(), V.ravel()
    depth = np.zeros_like(u)
    w_bed = np.zeros_like(u)
    for bed in spec.beds:
        depth += bed.depth(u, v)
        w_bed = np.maximum(w_bed, np.clip((1.0 - bed.radius_s(u, v)) / 0.05, 0.0, 1.0))
    fine = (u >= fu0) & (u <= fu1) & (v >= fv0) & (v <= fv1)
    relief = np.zeros_like(u)
    relief[fine] = w_bed[fine] * tx.bed_relief(noise, u[fine], v[fine]) + (1.0 - w_bed[fine]) * tx.skin_relief(
        noise, u[fine], v[fine]
    )
    if markers:
        relief[marker_square(spec, u, v)] = 0.0  # paper is smooth
    P = skin.point(u, v, relief - depth).reshape(len(vs), len(us), 3)
    n = np.cross(np.gradient(P, axis=1), np.gradient(P, axis=0))
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    nu, nv = len(us), len(vs)
    idx = np.arange(nu * nv).reshape(nv, nu)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    surf = SurfaceMesh(P.reshape(-1, 3), faces.astype(np.int64), np.stack([u, v], 1), n.reshape(-1, 3), relief)
    if spec.overhang is not None:
        surf = _add_lip(surf, spec, noise, h_fine)
    return surf


def _add_lip(surf: SurfaceMesh, spec: PhantomSpec, noise: tx.Noise, h_fine: float) -> SurfaceMesh:
    """Append an overhang's lip to the height field: the surface folds (skin over the bed over the cavity).

    The lip is meshed in the bed's polar coordinates: its top (intact skin with
    its relief) from the free edge ``s = lip_start_s(φ)`` to 1 mm past the
    outline, where it overlaps the skin, and its vertical free edge down to
    ``thickness_m``.  Rays from above meet the top first; the bed continues
    under it, seen only through the opening at an angle.
    """
    bed, oh, skin = spec.main_bed, spec.overhang, spec.skin
    a, b = bed.semi_axes_m
    n_phi = max(16, int(np.ceil(2 * oh.half_width_rad * max(a, b) * 1.3 / h_fine)))
    phi = np.linspace(oh.angle_rad - oh.half_width_rad, oh.angle_rad + oh.half_width_rad, n_phi)
    s0 = oh.lip_start_s(phi)
    s1 = np.full_like(s0, 1.0 + 0.001 / min(a, b))
    n_s = max(4, int(np.ceil(oh.extent * max(a, b) / h_fine)) + 4)
    t = np.linspace(0.0, 1.0, n_s)
    S = s0[None, :] + (s1 - s0)[None, :] * t[:, None]  # (n_s, n_phi): top rows, row 0 the free edge
    Phi = np.broadcast_to(phi, S.shape)
    u, v = bed.polar_uv(S.ravel(), Phi.ravel())
    h = tx.skin_relief(noise, u, v)
    top = skin.point(u, v, h).reshape(n_s, n_phi, 3)
    ue, ve = bed.polar_uv(s0, phi)
    rows = np.linspace(0.0, 1.0, 4)[1:]
    he = tx.skin_relief(noise, ue, ve)
    edge = np.stack([skin.point(ue, ve, he - r * (he + oh.thickness_m)) for r in rows])  # (3, n_phi, 3)
    grid = np.concatenate([edge[::-1], top])  # row 0 the bottom of the free edge
    nr = len(grid)
    uvs = np.concatenate(
        [np.broadcast_to(np.stack([ue, ve], -1), (len(rows), n_phi, 2)).reshape(-1, 2), np.stack([u, v], -1)]
    )
    lip_s = np.concatenate([np.zeros(len(rows) * n_phi), (S - s0[None, :]).ravel()])
    idx = np.arange(nr * n_phi).reshape(nr, n_phi) + len(surf.vertices)
    i0, i1, i2, i3 = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.stack([i0, i1, i2], 1), np.stack([i0, i2, i3], 1)])
    G = grid.reshape(nr, n_phi, 3)
    nrm = np.cross(np.gradient(G, axis=1), np.gradient(G, axis=0))
    nrm /= np.maximum(np.linalg.norm(nrm, axis=2, keepdims=True), 1e-12)
    nrm = nrm.reshape(-1, 3)
    nrm *= np.sign(np.sum(nrm * skin.normal(uvs[:, 0], uvs[:, 1]), axis=1) + 1e-9)[:, None]
    n_old = len(surf.vertices)
    return SurfaceMesh(
        np.concatenate([surf.vertices, G.reshape(-1, 3)]),
        np.concatenate([surf.faces, faces.astype(np.int64)]),
        np.concatenate([surf.uv, uvs]),
        np.concatenate([surf.normals, nrm]),
        np.concatenate([surf.relief, np.zeros(nr * n_phi)]),
        lip_s=np.concatenate([np.full(n_old, np.nan), lip_s]),
        n_height_faces=len(surf.faces),
    )


# -------------------------------------------------------------------------------------------------------- renderer
class PhantomRenderer:
    """Renders frames of one phantom sweep on demand (see :func:`woundview.phantom.render_phantom`)."""

    def __init__(
        self,
        spec: PhantomSpec,
        *,
        frames: int = 40,
        seed: int = 0,
        skin: str = "medium",
        markers: bool = True,
        width: int = 640,
        height: int = 480,
        poses: list[np.ndarray] | None = None,
    ) -> None:
        if skin not in tx.SKIN_TONES:
            raise InputError(f"phantom skin tone {skin!r}: expected one of {', '.join(tx.SKIN_TONES)}")
        if int(frames) < 1:
            raise InputError(f"phantom frames: expected at least 1, got {frames}")
        from .._o3d import open3d

        o3d = open3d()
        self.spec, self.seed, self.tone, self.markers = spec, int(seed), skin, bool(markers)
        if poses is not None and len(poses) < 1:
            raise InputError("phantom poses: expected at least one T_world_camera")
        self.n_frames = int(frames) if poses is None else len(poses)
        self.blur_px = 0.6
        self.intrinsics = d435_intrinsics(width, height)
        self.noise = tx.Noise(self.seed)
        self.surface = build_surface(spec, self.noise, markers=self.markers)
        self._lip_faces = self.surface.lip_faces if self.surface.n_height_faces is not None else None
        # ``poses`` (T_world_camera, wound at the world origin) replaces the default arc: other sweeps.
        self.poses = (
            hand_held_arc(self.n_frames, self.seed)
            if poses is None
            else [np.asarray(p, dtype=float).copy() for p in poses]
        )
        self.z_background = spec.skin.lowest_z() - 0.02
        self.scene = o3d.t.geometry.RaycastingScene()
        self.skin_id = self.scene.add_triangles(
            o3d.core.Tensor(self.surface.vertices.astype(np.float32)),
            o3d.core.Tensor(self.surface.faces.astype(np.uint32)),
        )
        B = 1.5
        bg = np.array(
            [
                [-B, -B, self.z_background],
                [B, -B, self.z_background],
                [B, B, self.z_background],
                [-B, B, self.z_background],
            ],
            np.float32,
        )
        self.bg_id = self.scene.add_triangles(
            o3d.core.Tensor(bg), o3d.core.Tensor(np.array([[0, 1, 2], [0, 2, 3]], np.uint32))
        )
        self._o3d = o3d
        self._marker_cells = [tx.marker_pattern(0), tx.marker_pattern(1)]
        self._bed_boxes = [b.bounds_uv(0.001) for b in spec.beds]
        self._vertex_rgb, wet = self._vertex_albedo()
        # interpolated per pixel: skin coordinates, albedo, wetness (shading uses the hit triangle's own normal:
        # 0.3 mm facets are finer than a pixel, and gathering vertex normals too cost a third of the frame time)
        self._vertex_attr = np.concatenate([self.surface.uv, self._vertex_rgb, wet[:, None]], axis=1).astype(np.float32)
        # the sheet's texture, 2 mm texels over ±1 m, looked up with cv2.remap (evaluating noise per pixel cost 70 ms)
        self._bg_extent, self._bg_texel = 1.0, 0.002
        g = (np.arange(int(2 * self._bg_extent / self._bg_texel)) + 0.5) * self._bg_texel - self._bg_extent
        gx, gy = np.meshgrid(g, g)
        self._bg_tex = (
            tx.background_albedo(self.noise, gx.ravel(), gy.ravel()).reshape(len(g), len(g), 3).astype(np.float32)
        )
        K = self.intrinsics
        uu, vv = np.meshgrid(np.arange(K.width, dtype=float), np.arange(K.height, dtype=float))
        self._dirs_camera = (
            np.stack([(uu - K.cx) / K.fx, (vv - K.cy) / K.fy, np.ones_like(uu)], -1).reshape(-1, 3).astype(np.float32)
        )

    # -- rays --------------------------------------------------------------------------------------------------
    def _cast(self, i: int) -> dict:
        T = self.poses[i]
        R = T[:3, :3].astype(np.float32)
        dc = self._dirs_camera  # camera z = 1 → t_hit is the depth
        # broadcasting, not a (N,3)@(3,3) matmul: numpy's BLAS path took 60 ms for that shape
        dirs = dc[:, :1] * R[:, 0] + dc[:, 1:2] * R[:, 1] + R[:, 2]
        rays = np.empty((len(dirs), 6), np.float32)
        rays[:, :3] = T[:3, 3]
        rays[:, 3:] = dirs
        ans = self.scene.cast_rays(self._o3d.core.Tensor(rays))
        return {
            "t": ans["t_hit"].numpy(),
            "gid": ans["geometry_ids"].numpy(),
            "pid": ans["primitive_ids"].numpy(),
            "buv": ans["primitive_uvs"].numpy(),
            "n": ans["primitive_normals"].numpy(),
            "dirs": dirs,
        }

    def _interp(self, hit: dict, sel: np.ndarray, attr: np.ndarray) -> np.ndarray:
        f = self.surface.faces[hit["pid"][sel]]
        b = hit["buv"][sel]
        w0 = 1.0 - b[:, 0] - b[:, 1]
        return w0[:, None] * attr[f[:, 0]] + b[:, :1] * attr[f[:, 1]] + b[:, 1:2] * attr[f[:, 2]]

    def _mask_from_uv(self, uv: np.ndarray) -> np.ndarray:
        """True where skin coordinates lie inside any bed (tested only inside each bed's bounding box)."""
        inside = np.zeros(len(uv), bool)
        for bed, (u0, u1, v0, v1) in zip(self.spec.beds, self._bed_boxes):
            cand = np.flatnonzero((uv[:, 0] >= u0) & (uv[:, 0] <= u1) & (uv[:, 1] >= v0) & (uv[:, 1] <= v1))
            if len(cand):
                inside[cand[bed.radius_s(uv[cand, 0], uv[cand, 1]) < 1.0]] = True
        return inside

    def mask(self, i: int) -> np.ndarray:
        """Ground-truth mask of frame i: the pixel's ray hits a wound bed (any bed)."""
        hit = self._cast(i)
        skin = hit["gid"] == self.skin_id
        return self._mask(skin, self._interp(hit, skin, self.surface.uv.astype(np.float32)), hit["pid"][skin])

    def _mask(self, skin: np.ndarray, uv: np.ndarray, pid: np.ndarray) -> np.ndarray:
        K = self.intrinsics
        m = np.zeros(K.height * K.width, bool)
        inside = self._mask_from_uv(uv)
        if self._lip_faces is not None:
            inside &= ~self._lip_faces[pid]  # an overhang's lip is skin, although it lies over the bed
        m[np.flatnonzero(skin)[inside]] = True
        return m.reshape(K.height, K.width)

    # -- one frame ---------------------------------------------------------------------------------------------
    def render(self, i: int) -> tuple[RGBDFrame, np.ndarray]:
        """Frame i (colour, noisy depth) and its ground-truth mask."""
        import cv2

        if not 0 <= i < self.n_frames:
            raise InputError(f"phantom frame {i}: expected 0..{self.n_frames - 1}")
        K = self.intrinsics
        H, W = K.height, K.width
        rng = np.random.default_rng([self.seed, i, 0xF4A])
        hit = self._cast(i)
        skin = hit["gid"] == self.skin_id
        bg = hit["gid"] == self.bg_id
        a = self._interp(hit, skin, self._vertex_attr)  # uv, albedo, wetness
        uv = a[:, :2]
        mask = self._mask(skin, uv, hit["pid"][skin])
        t = hit["t"]
        dirs = hit["dirs"]
        dnorm = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)

        # ---- colour: albedo × (ambient + Lambert) under a fixed room light, plus a specular highlight on the wet bed
        albedo = np.zeros((H * W, 3), np.float32)
        normal = np.zeros((H * W, 3), np.float32)
        wet = np.zeros(H * W, np.float32)
        col = a[:, 2:5]
        if self.markers:
            col = self._paint_markers(col, uv, skin)
        albedo[skin] = col
        normal[skin] = hit["n"][skin]
        wet[skin] = a[:, 5]
        if bg.any():
            T = self.poses[i]
            xb = T[0, 3] + t[bg] * dirs[bg, 0]
            yb = T[1, 3] + t[bg] * dirs[bg, 1]
            albedo[bg] = self._background_lookup(xb, yb)
            normal[bg] = (0.0, 0.0, 1.0)
        light = LIGHT_DIR_WORLD.astype(np.float32)
        lam = np.clip(normal @ light, 0.0, 1.0)
        rgb = albedo * (0.42 + 0.62 * lam)[:, None]
        half = light[None, :] - dnorm
        half /= np.linalg.norm(half, axis=1, keepdims=True)
        spec_term = np.clip(np.sum(normal * half, axis=1), 0.0, 1.0) ** 80 * wet * 0.9
        rgb += spec_term[:, None]
        rgb = cv2.GaussianBlur(rgb.reshape(H, W, 3), (0, 0), self.blur_px)  # optics
        rgb += rng.standard_normal((H, W, 3), dtype=np.float32) * 0.008
        rgb += rng.standard_normal((H, W, 1), dtype=np.float32) * 0.004
        color = np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)

        # ---- depth
        depth = self._d435_depth(t, hit["n"], dnorm, rng).reshape(H, W)
        frame = RGBDFrame(color, depth, index=i, timestamp_s=i / 30.0)
        return frame, mask

    def _background_lookup(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        import cv2

        B, px = self._bg_extent, self._bg_texel
        n = len(x)
        rows = -(-n // 1024)  # cv2.remap maps must be under 32767 wide
        mx = np.zeros(rows * 1024, np.float32)
        my = np.zeros(rows * 1024, np.float32)
        mx[:n] = (x + B) / px - 0.5
        my[:n] = (y + B) / px - 0.5
        out = cv2.remap(
            self._bg_tex,
            mx.reshape(rows, 1024),
            my.reshape(rows, 1024),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REFLECT,
        )
        return out.reshape(-1, 3)[:n]

    def _paint_markers(self, col: np.ndarray, uv: np.ndarray, skin: np.ndarray) -> np.ndarray:
        """ArUco markers as paper on the skin, box-filtered over each pixel's footprint (4 sub-samples)."""
        K = self.intrinsics
        spec = self.spec
        side, border = spec.marker_side_m, spec.marker_border_m
        n_px = K.height * K.width
        uimg = np.full(n_px, np.nan, np.float32)
        vimg = np.full(n_px, np.nan, np.float32)
        uimg[skin], vimg[skin] = uv[:, 0], uv[:, 1]

        def deriv(img: np.ndarray, pix: np.ndarray, step: int) -> np.ndarray:
            """Central difference of a skin-coordinate image at flat pixel indices (0 off the skin)."""
            a = img[np.clip(pix + step, 0, n_px - 1)]
            b = img[np.clip(pix - step, 0, n_px - 1)]
            return np.nan_to_num(0.5 * (a - b))

        flat = np.flatnonzero(skin)
        col = col.copy()
        for mid, (mu, mv) in enumerate(spec.markers_uv_m):
            x, y = uv[:, 0] - mu, uv[:, 1] - mv
            paper = np.flatnonzero((np.abs(x) <= side / 2 + border) & (np.abs(y) <= side / 2 + border))
            if not len(paper):
                continue
            x, y = x[paper], y[paper]
            pix = flat[paper]
            dux, duy = deriv(uimg, pix, 1), deriv(uimg, pix, K.width)
            dvx, dvy = deriv(vimg, pix, 1), deriv(vimg, pix, K.width)
            cells = self._marker_cells[mid]
            val = np.zeros(len(pix))
            for ox, oy in ((-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25)):
                xs = x + ox * dux + oy * duy
                ys = y + ox * dvx + oy * dvy
                ci = np.floor((xs + side / 2) / side * 6).astype(int)
                ri = np.floor((side / 2 - ys) / side * 6).astype(int)  # row 0 at the head side (image top)
                ok = (ci >= 0) & (ci < 6) & (ri >= 0) & (ri < 6)
                cell = np.ones(len(pix))
                cell[ok] = cells[ri[ok], ci[ok]]
                val += 0.25 * cell
            col[paper] = (0.07 + 0.85 * val)[:, None] * np.array([1.0, 0.99, 0.96])[None, :]
        return col

    def _d435_depth(self, t: np.ndarray, n_geom: np.ndarray, dnorm: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Noisy, quantised D435-like depth (m, float32) from the exact depth ``t`` (inf = no hit).

        σ_z(z) = z²·0.08/(383·0.050) (Intel's RMS model: 0.85 mm at 45 cm), half
        of its variance white per pixel and half correlated (Gaussian, σ 1.5 px),
        rounded to 1 mm units; 1 % random dropouts, rising from 60° of incidence
        to none beyond 75°.
        """
        import cv2

        K = self.intrinsics
        H, W = K.height, K.width
        valid = np.isfinite(t)
        z = np.where(valid, t, np.float32(0.0)).astype(np.float32)
        cos_inc = np.abs(np.sum(n_geom * dnorm, axis=1))
        white = rng.standard_normal(H * W, dtype=np.float32)
        corr = cv2.GaussianBlur(
            rng.standard_normal((H, W), dtype=np.float32), (0, 0), DEPTH_CORRELATION_PX, borderType=cv2.BORDER_REFLECT
        ).ravel()
        corr /= corr.std()
        noise = (
            np.float32(np.sqrt(1.0 - DEPTH_CORRELATED_FRACTION)) * white
            + np.float32(np.sqrt(DEPTH_CORRELATED_FRACTION)) * corr
        )
        z = z + depth_sigma_m(z).astype(np.float32) * noise
        c60, cmax = np.cos(np.deg2rad(60.0)), np.cos(np.deg2rad(MAX_INCIDENCE_DEG))
        ramp = np.clip((c60 - cos_inc) / (c60 - cmax), 0.0, 1.0)
        p_drop = DROPOUT_FRACTION + 0.35 * ramp * ramp
        drop = (rng.random(H * W, dtype=np.float32) < p_drop) | (cos_inc < cmax) | ~valid
        z = np.round(z * np.float32(1000.0)) / np.float32(1000.0)  # 1 mm depth units
        z[drop] = 0.0
        return z.astype(np.float32)

    def _vertex_albedo(self) -> tuple[np.ndarray, np.ndarray]:
        """Albedo (N, 3, 0..1) and wetness (N,) of the surface vertices: skin, pink rim, beds (markers apart).

        The vertices are 0.3 mm apart around the wound, finer than a pixel's
        footprint (≈0.7 mm at 45 cm), so interpolating vertex colour loses nothing there.
        """
        u, v = self.surface.uv[:, 0], self.surface.uv[:, 1]
        col = tx.skin_albedo(self.noise, u, v, self.tone)
        s = np.stack([bed.radius_s(u, v) for bed in self.spec.beds])
        s_min, ibed = s.min(axis=0), np.argmin(s, axis=0)
        rim = tx.rim_blend(s_min)[:, None] * 0.7
        tone = tx.SKIN_TONES[self.tone].mean() / tx.SKIN_TONES["medium"].mean()
        col = col * (1 - rim) + tx.RIM_COLOR[None, :] * min(1.0, tone**0.4) * rim
        wet = np.zeros(len(u))
        lip = np.zeros(len(u), bool) if self.surface.lip_s is None else np.isfinite(self.surface.lip_s)
        for k, bed in enumerate(self.spec.beds):
            sel = (s_min < 1.0) & (ibed == k) & ~lip
            if sel.any():
                col[sel], wet[sel] = tx.bed_albedo(self.noise, u[sel], v[sel], s_min[sel], bed.slough_fraction)
        if lip.any():  # the lip is skin with the pink rim at its free edge
            rim = tx.rim_blend(1.0 + self.surface.lip_s[lip])[:, None] * 0.7
            col[lip] = (
                tx.skin_albedo(self.noise, u[lip], v[lip], self.tone) * (1 - rim)
                + tx.RIM_COLOR[None, :] * min(1.0, tone**0.4) * rim
            )
        return col, wet

    def vertex_colors(self) -> np.ndarray:
        """Vertex colours (uint8 RGB) of the surface for the ground-truth PLY (markers grey)."""
        col = self._vertex_rgb.copy()
        if self.markers:
            col[marker_square(self.spec, self.surface.uv[:, 0], self.surface.uv[:, 1])] = 0.5
        return np.clip(np.round(col * 255), 0, 255).astype(np.uint8)
