"""Exact ground truth of a phantom, computed from its analytic description.

Nothing here looks at rendered frames, and nothing uses woundview's
measurement code: the numbers come from the outline curve sampled densely and
from a fine mesh of the bed built in the bed's own polar coordinates (so its
border *is* the outline), without the sub-millimetre relief that is rendered
— the wound at the scale a clinician measures it.

Definitions (mm, mm², mm³ at this edge):

* ``perimeter_mm`` — length of the outline on the intact skin (20 000 samples);
* ``area_mm2`` — surface area of the bed surface (sum of the fine mesh's triangles);
* ``box_*_mm`` — extents of the minimum-volume oriented box of the bed mesh
  (``trimesh.bounds.oriented_bounds``), largest to smallest;
* ``length_mm`` / ``width_mm`` — extents of the outline along / across the
  head-to-toe direction measured along the skin (the skins are developable,
  so these are differences of unrolled skin coordinates);
* ``max_depth_mm`` / ``mean_depth_mm`` — depth below the intact skin along its
  normal: the maximum, and the mean over the bed's surface area;
* ``volume_mm3`` — volume between the intact skin and the bed:
  ``∫∫ (d − κ d²/2) du dv`` for depth ``d`` and skin curvature ``κ`` (exact for
  an offset along the normal of a plane or a cylinder).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from ..types import MEASUREMENTS_SCHEMA, Mesh, invert_rigid
from .shapes import PhantomSpec, Skin, WoundBed

__all__ = ["PhantomGroundTruth", "bed_mesh", "bed_measurements", "phantom_measurements", "SCHEMA"]

SCHEMA = MEASUREMENTS_SCHEMA  # the ground truth is a measurements.json document
HEAD_AXIS_WORLD = np.array([0.0, 1.0, 0.0])

NOTES = {
    "perimeter_mm": "length of the analytic outline on the intact skin, 20000 samples",
    "area_mm2": "surface area of the bed: sum of triangle areas of a fine polar mesh of the analytic bed "
    "(no sub-millimetre relief)",
    "box_length_mm": "largest extent of the minimum-volume oriented box of the bed mesh (trimesh oriented_bounds)",
    "box_width_mm": "middle extent of that box",
    "box_depth_mm": "smallest extent of that box (not the wound's depth)",
    "length_mm": "extent of the outline along the head-to-toe direction (world +Y), along the skin "
    "(unrolled skin coordinate)",
    "width_mm": "extent of the outline perpendicular to the head-to-toe direction, along the skin",
    "max_depth_mm": "deepest point of the bed below the intact skin along the skin normal",
    "mean_depth_mm": "depth below the intact skin along its normal, averaged over the bed's surface area",
    "volume_mm3": "volume between the intact skin and the bed: integral of (d - k d^2/2) over skin area",
    "head_direction": "unit head-to-toe direction (toward the head) in the reference camera frame (frame 0)",
}


def bed_mesh(
    skin: Skin, bed: WoundBed, *, n_phi: int = 1440, n_s: int = 200
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fine mesh of a bed in polar coordinates: (vertices world (N, 3), faces (M, 3), skin uv (N, 2)).

    Vertex 0 is the centre; then ``n_s`` rings of ``n_phi`` vertices, the last
    ring exactly on the outline (depth 0 there).
    """
    phi = np.linspace(0.0, 2 * np.pi, n_phi, endpoint=False)
    s = np.linspace(0.0, 1.0, n_s + 1)[1:]
    if bed.wall == "rim":
        # a wall that meets the skin vertically: rings crowd toward the outline (spacing ~(1-s)^(2/3)) so that
        # the last ring sits 1e-7 inside the outline, below 1 % of the depth, and the wall is not one long chord
        s = 1.0 - (1.0 - s) ** 3
    S, P = np.meshgrid(s, phi, indexing="ij")  # (n_s, n_phi)
    u, v = bed.polar_uv(S.ravel(), P.ravel())
    u = np.concatenate([[bed.center_uv_m[0]], u])
    v = np.concatenate([[bed.center_uv_m[1]], v])
    d = bed.depth(u, v)
    d[-n_phi:] = 0.0  # exactly on the outline
    verts = skin.point(u, v, -d)
    faces = []
    j = np.arange(n_phi)
    jn = (j + 1) % n_phi
    faces.append(np.stack([np.zeros(n_phi, int), 1 + j, 1 + jn], axis=1))  # centre fan
    for r in range(n_s - 1):
        a, b = 1 + r * n_phi, 1 + (r + 1) * n_phi
        faces.append(np.stack([a + j, b + j, b + jn], axis=1))
        faces.append(np.stack([a + j, b + jn, a + jn], axis=1))
    return verts, np.concatenate(faces).astype(np.int64), np.stack([u, v], axis=1)


def _tri_areas(p: np.ndarray, f: np.ndarray) -> np.ndarray:
    t = p[f]
    return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)


def _max_depth(bed: WoundBed, uv: np.ndarray, d: np.ndarray) -> float:
    from scipy.optimize import minimize

    if bed.depth_m <= 0:
        return 0.0
    k = int(np.argmax(d))
    res = minimize(
        lambda x: -float(bed.depth(x[0], x[1])), uv[k], method="Nelder-Mead", options={"xatol": 1e-8, "fatol": 1e-12}
    )
    return max(float(d[k]), float(-res.fun))


def _min_box_extents(points: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Extents (largest first) of the smaller of two candidate minimum-volume boxes.

    ``trimesh.bounds.oriented_bounds`` is a search over hull-face directions
    and can miss the optimum (on the 6 mm bowl it returned a 6.12 mm third
    extent); the box with one axis on the skin normal at the bed's centre and
    the minimum-area rectangle across it is the other candidate.
    """
    import trimesh

    with np.errstate(invalid="ignore", divide="ignore"):
        cands = [np.asarray(trimesh.bounds.oriented_bounds(points)[1], float)]
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    _, rect = trimesh.bounds.oriented_bounds_2D(points @ np.stack([e1, e2], axis=1))
    cands.append(np.array([rect[0], rect[1], np.ptp(points @ n)], float))
    best = min(cands, key=lambda e: float(np.prod(e)) if np.prod(e) > 0 else float(e[e > 0].prod()))
    return np.sort(best)[::-1]


def bed_measurements(skin: Skin, bed: WoundBed) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray]:
    """Measurements (mm units) of one bed, its fine mesh (vertices, faces) and its outline on the skin (world)."""

    n_phi = 1440
    verts, faces, uv = bed_mesh(skin, bed, n_phi=n_phi)
    d = bed.depth(uv[:, 0], uv[:, 1])
    d[-n_phi:] = 0.0
    areas = _tri_areas(verts, faces)
    area = float(areas.sum())

    outline_uv = bed.outline_uv(20000)
    outline = skin.point(outline_uv[:, 0], outline_uv[:, 1], 0.0)
    perimeter = float(np.linalg.norm(np.roll(outline, -1, axis=0) - outline, axis=1).sum())

    # volume: ∫∫ (d − κ d²/2) over the skin area, with the same triangulation in flat skin coordinates
    kappa = skin.curvature_u + skin.curvature_v
    uv3 = np.concatenate([uv, np.zeros((len(uv), 1))], axis=1)
    skin_areas = _tri_areas(uv3, faces)
    c = uv[faces].mean(axis=1)
    dc = bed.depth(c[:, 0], c[:, 1])
    volume = float(np.sum(skin_areas * (dc - 0.5 * kappa * dc * dc)))
    mean_depth = float(np.sum(areas * d[faces].mean(axis=1)) / area)
    max_depth = _max_depth(bed, uv, d)

    # oriented_bounds tries every convex-hull face: on the 290k-vertex mesh that took 50-100 s; a 360x48 mesh of the
    # same bed takes 0.6 s and moves the extents by < 0.05 mm (its outline chord error is 1 µm).
    coarse, _, _ = bed_mesh(skin, bed, n_phi=360, n_s=48)
    ext = _min_box_extents(coarse, skin.normal(*bed.center_uv_m))
    m = {
        "perimeter_mm": perimeter * 1e3,
        "area_mm2": area * 1e6,
        "box_length_mm": float(ext[0]) * 1e3,
        "box_width_mm": float(ext[1]) * 1e3,
        "box_depth_mm": float(ext[2]) * 1e3,
        "length_mm": float(np.ptp(outline_uv[:, 1])) * 1e3,
        "width_mm": float(np.ptp(outline_uv[:, 0])) * 1e3,
        "max_depth_mm": max_depth * 1e3,
        "mean_depth_mm": mean_depth * 1e3,
        "volume_mm3": volume * 1e9,
    }
    return m, verts, faces, outline


@functools.lru_cache(maxsize=16)
def phantom_measurements(spec: PhantomSpec) -> tuple[dict, tuple[Mesh, ...], np.ndarray]:
    """Measurements of the main bed (plus ``other_beds``), the fine bed meshes (world) and the main outline.

    Depends on the preset only (not on seed, skin tone or markers), so it is cached.
    """
    meshes, first, outline = [], None, None
    others = []
    for i, bed in enumerate(spec.beds):
        m, _, _, o = bed_measurements(spec.skin, bed)
        # the kept mesh: 720 x 120 (its outline chord error is 0.3 µm on a 25 mm radius; 2.5 MB instead of 11 MB)
        verts, faces, _ = bed_mesh(spec.skin, bed, n_phi=720, n_s=120)
        meshes.append(Mesh(verts, faces, frame="world"))
        if i == 0:
            first, outline = m, o
        else:
            others.append(m["area_mm2"])
    first = dict(first)
    first["other_beds"] = {"count": len(others), "area_mm2": others}
    if spec.overhang is not None:
        first["undermining"] = undermining(spec)
    return first, tuple(meshes), outline


def undermining(spec: PhantomSpec) -> dict:
    """How much of the main bed lies under the overhanging lip (the cavity the camera cannot see)."""
    bed, oh = spec.main_bed, spec.overhang
    verts, faces, uv = bed_mesh(spec.skin, bed, n_phi=1440, n_s=200)
    areas = _tri_areas(verts, faces)
    c = uv[faces].mean(axis=1)
    a, b = bed.semi_axes_m
    x, y = bed.local(c[:, 0], c[:, 1])
    phi = np.arctan2(y / b, x / a)
    covered = bed.radius_s(c[:, 0], c[:, 1]) > oh.lip_start_s(phi)
    # the lip's reach along the skin at its widest: from its free edge to the outline
    phi0 = np.array([oh.angle_rad])
    edge = np.array(bed.polar_uv(oh.lip_start_s(phi0), phi0)).ravel()
    rim = np.array(bed.polar_uv(np.ones(1), phi0)).ravel()
    return {
        "covered_area_mm2": float(areas[covered].sum()) * 1e6,
        "opening_area_mm2": float(areas[~covered].sum()) * 1e6,
        "max_undermining_mm": float(np.linalg.norm(rim - edge)) * 1e3,
        "lip_thickness_mm": oh.thickness_m * 1e3,
        "note": "the ground truth is the whole bed; the lip hides covered_area_mm2 of it from every view",
    }


@dataclass
class PhantomGroundTruth:
    """Exact ground truth of a rendered phantom (world frame, metres; see the module docstring).

    ``masks[i]`` is True where frame i's pixel ray hits any wound bed;
    ``T_world_camera[i]`` is frame i's pose; ``surface`` is the rendered skin
    and beds *with* the sub-millimetre relief; ``wound_bed`` is the main bed's
    fine mesh *without* it; ``measurements`` is what ``measurements.json`` holds.
    """

    spec: PhantomSpec
    masks: dict[int, np.ndarray]
    T_world_camera: list[np.ndarray]
    surface: Mesh
    wound_bed: Mesh
    measurements: dict
    other_beds: list[Mesh] = field(default_factory=list)
    outline_world: np.ndarray | None = None  # (N, 3) the main bed's outline on the skin

    @property
    def T_world_reference(self) -> np.ndarray:
        return self.T_world_camera[0]

    def T_reference_camera(self, i: int) -> np.ndarray:
        return invert_rigid(self.T_world_reference) @ self.T_world_camera[i]


def measurements_json(spec: PhantomSpec, T_world_camera: list[np.ndarray], *, phantom: dict) -> dict:
    """The ``gt/measurements.json`` content: the measure command's keys plus how each was computed."""
    m, _, _ = phantom_measurements(spec)
    T_wr = T_world_camera[0]
    head_ref = T_wr[:3, :3].T @ HEAD_AXIS_WORLD
    out = {"schema": SCHEMA}
    out.update({k: float(v) for k, v in m.items() if k not in ("other_beds", "undermining")})
    out["uncertainty"] = {k: 0.0 for k in NOTES if k.endswith(("_mm", "_mm2", "_mm3"))}
    out["other_beds"] = m["other_beds"]
    if "undermining" in m:
        out["undermining"] = m["undermining"]
    out["head_direction"] = [float(x) for x in head_ref / np.linalg.norm(head_ref)]
    out["head_direction_world"] = HEAD_AXIS_WORLD.tolist()
    out["reference_frame"] = 0
    out["T_world_reference"] = [float(x) for x in T_wr.reshape(-1)]
    out["quality"] = {"status": "ok", "reasons": ["ground truth of a synthetic phantom"]}
    out["phantom"] = phantom
    out["notes"] = dict(NOTES)
    return out
