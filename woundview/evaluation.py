"""Accuracy of a reconstruction against a ground-truth surface (the reference paper's metrics).

Both surfaces are sampled uniformly (meshes by area; a point cloud is thinned
on a voxel grid of the same spacing) and kept within a sphere around the wound
bed: centre = the bed's area centroid, radius = 1.25 × the bed's largest
centre-to-vertex distance + 5 mm.  Then, in millimetres:

* AD   — the mean of the two directed mean nearest-point distances;
* HD   — the larger of the two directed maxima;
* HD90 — the larger of the two directed 90th percentiles;
* NC   — the mean of |n · n'| over nearest points, both ways (1 = aligned normals).

They are reported raw and after point-to-point ICP of the reconstruction onto
the ground truth (the paper reports after ICP from a manual initialisation;
"raw" shows what registration alone achieved).  Keyframe pose error is the
mean displacement of the ground-truth wound-bed points between the estimated
and the true ``T_reference_keyframe``: what a pose error does where it matters.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .errors import InputError
from .types import Mesh, apply

__all__ = [
    "SurfaceMetrics",
    "evaluation_sphere",
    "sample_mesh",
    "surface_metrics",
    "evaluate_surface",
    "pose_displacement_m",
]


@dataclass
class SurfaceMetrics:
    ad_mm: float
    hd_mm: float
    hd90_mm: float
    nc: float
    n_reconstruction: int
    n_ground_truth: int
    # directed parts, for diagnosis: reconstruction → gt (accuracy) and gt → reconstruction (completeness)
    accuracy_mean_mm: float = float("nan")
    completeness_mean_mm: float = float("nan")

    def to_dict(self) -> dict:
        return {k: float(v) if isinstance(v, (float, np.floating)) else v for k, v in asdict(self).items()}


def _centroid_and_radius(bed: Mesh) -> tuple[np.ndarray, float]:
    tri = bed.vertices_m[bed.faces]
    a = bed.face_areas_m2()
    c = (tri.mean(axis=1) * a[:, None]).sum(axis=0) / a.sum()
    return c, float(np.linalg.norm(bed.vertices_m - c, axis=1).max())


def evaluation_sphere(wound_bed: Mesh) -> tuple[np.ndarray, float]:
    """(centre, radius) in the bed's frame: the area centroid and 1.25 × max centre-to-vertex distance + 5 mm."""
    if wound_bed.n_faces == 0:
        raise InputError("evaluation: the wound-bed mesh has no faces")
    c, r = _centroid_and_radius(wound_bed)
    return c, 1.25 * r + 0.005


def sample_mesh(
    mesh: Mesh, spacing_m: float, *, centre: np.ndarray | None = None, radius: float | None = None, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Points uniformly on the mesh (about one per spacing² of area) and their face normals.

    With ``centre``/``radius`` only faces that reach into that sphere are sampled (points are not cropped here).
    """
    V, F = mesh.vertices_m, mesh.faces
    if len(F) == 0:
        raise InputError("evaluation: the mesh has no faces")
    if centre is not None:
        d = np.linalg.norm(V - centre, axis=1)
        F = F[(d[F] <= radius + 2 * spacing_m).any(axis=1)]
        if len(F) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3))
    tri = V[F]
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cr, axis=1)
    ok = area > 0
    tri, cr, area = tri[ok], cr[ok], area[ok]
    n = max(1, int(round(area.sum() / spacing_m**2)))
    rng = np.random.default_rng(seed)
    face = rng.choice(len(tri), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    b0, b1, b2 = 1 - s, s * (1 - r2), s * r2
    t = tri[face]
    P = b0[:, None] * t[:, 0] + b1[:, None] * t[:, 1] + b2[:, None] * t[:, 2]
    N = cr[face] / (2 * area[face])[:, None]
    return P, N


def _cloud_samples(points: np.ndarray, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    from ._o3d import open3d

    o3d = open3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, float)))
    pc = pc.voxel_down_sample(spacing_m)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(20))
    return np.asarray(pc.points), np.asarray(pc.normals)


def surface_metrics(
    rec_points: np.ndarray, rec_normals: np.ndarray, gt_points: np.ndarray, gt_normals: np.ndarray
) -> SurfaceMetrics:
    """AD, HD, HD90 (mm) and NC of two already sampled and cropped point sets with unit normals."""
    from scipy.spatial import cKDTree

    if len(rec_points) == 0 or len(gt_points) == 0:
        nan = float("nan")
        return SurfaceMetrics(nan, nan, nan, nan, len(rec_points), len(gt_points))
    d_rg, i_rg = cKDTree(gt_points).query(rec_points, k=1)
    d_gr, i_gr = cKDTree(rec_points).query(gt_points, k=1)
    nc_rg = np.abs(np.einsum("ij,ij->i", rec_normals, gt_normals[i_rg])).mean()
    nc_gr = np.abs(np.einsum("ij,ij->i", gt_normals, rec_normals[i_gr])).mean()
    return SurfaceMetrics(
        ad_mm=1000 * 0.5 * (d_rg.mean() + d_gr.mean()),
        hd_mm=1000 * max(d_rg.max(), d_gr.max()),
        hd90_mm=1000 * max(np.percentile(d_rg, 90), np.percentile(d_gr, 90)),
        nc=float(0.5 * (nc_rg + nc_gr)),
        n_reconstruction=len(rec_points),
        n_ground_truth=len(gt_points),
        accuracy_mean_mm=1000 * float(d_rg.mean()),
        completeness_mean_mm=1000 * float(d_gr.mean()),
    )


def evaluate_surface(
    reconstruction: Mesh | np.ndarray,
    gt_surface: Mesh,
    wound_bed: Mesh,
    *,
    spacing_m: float = 0.25e-3,
    icp: bool = True,
    icp_max_distance_m: float = 0.003,
) -> dict[str, SurfaceMetrics | np.ndarray]:
    """Metrics of ``reconstruction`` (a mesh, or points (N, 3)) against ``gt_surface``, in the same frame.

    Returns ``{"raw": SurfaceMetrics, "icp": SurfaceMetrics, "T_icp": 4×4}`` (the ICP entries only with ``icp``).
    """
    centre, radius = evaluation_sphere(wound_bed)
    gp, gn = sample_mesh(gt_surface, spacing_m, centre=centre, radius=radius, seed=1)
    keep = np.linalg.norm(gp - centre, axis=1) <= radius
    gp, gn = gp[keep], gn[keep]
    margin = radius + 0.005  # a margin so that ICP can move points into the sphere
    if isinstance(reconstruction, Mesh):
        rp, rn = sample_mesh(reconstruction, spacing_m, centre=centre, radius=margin, seed=2)
    else:
        pts = np.asarray(reconstruction, float)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise InputError(f"evaluation: expected a Mesh or points (N, 3), got shape {pts.shape}")
        pts = pts[np.linalg.norm(pts - centre, axis=1) <= margin]
        rp, rn = _cloud_samples(pts, spacing_m) if len(pts) else (np.zeros((0, 3)), np.zeros((0, 3)))

    def cropped(P, N):
        k = np.linalg.norm(P - centre, axis=1) <= radius
        return P[k], N[k]

    out: dict = {"raw": surface_metrics(*cropped(rp, rn), gp, gn)}
    if icp and len(rp) >= 10:
        from ._o3d import open3d

        o3d = open3d()
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rp))
        dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(gp))
        reg = o3d.pipelines.registration.registration_icp(
            src,
            dst,
            icp_max_distance_m,
            np.eye(4),
            o3d.pipelines.registration.TransformationEstimationPointToPoint(),
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=50),
        )
        T = np.asarray(reg.transformation)
        out["icp"] = surface_metrics(*cropped(apply(T, rp), rn @ T[:3, :3].T), gp, gn)
        out["T_icp"] = T
    return out


def pose_displacement_m(T_est: np.ndarray, T_true: np.ndarray, points_reference: np.ndarray) -> float:
    """Mean displacement of ``points_reference`` (the gt bed, reference frame) between two T_reference_keyframe.

    A point p of the reference frame is seen by the keyframe at inv(T_true) p; the estimate maps that back to
    T_est inv(T_true) p.  The result is the mean of ‖T_est inv(T_true) p − p‖ over the points.
    """
    from .types import invert_rigid

    P = np.asarray(points_reference, float)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0:
        raise InputError(f"pose displacement: expected points (N, 3), got shape {P.shape}")
    D = np.asarray(T_est, float) @ invert_rigid(np.asarray(T_true, float))
    return float(np.linalg.norm(apply(D, P) - P, axis=1).mean())
