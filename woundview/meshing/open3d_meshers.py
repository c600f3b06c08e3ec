"""Open3D's meshers behind the common interface: screened Poisson (trimmed), ball pivoting, alpha shape."""

from __future__ import annotations

import numpy as np

from ..types import Mesh
from .common import (
    MeshResult,
    from_o3d,
    o3d_cloud,
    orient_towards,
    spacing,
)
from .options import AlphaShapeOptions, BallPivotingOptions, PoissonOptions

# --------------------------------------------------------------------------- Open3D meshers


def mesh_poisson(P, C, camera_m, opts: PoissonOptions) -> MeshResult:
    from .._o3d import open3d

    o3d = open3d()
    pc = o3d_cloud(P, C, camera_m)
    # one thread: with more, the vertices differ between identical runs by up to 0.1 mm (measured on pis4);
    # one thread also costs less CPU time (3.3 vs 3.7 s)
    tm, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pc, depth=opts.depth, n_threads=1)
    dens = np.asarray(dens)
    info = {"depth": opts.depth, "trimmed": opts.trim}
    if opts.trim and len(dens):
        from scipy.spatial import cKDTree

        V = np.asarray(tm.vertices)
        dist, _ = cKDTree(P).query(V, k=1)
        far = dist > opts.max_distance_factor * spacing(P)
        low = dens < np.quantile(dens, opts.density_quantile)
        tm.remove_vertices_by_mask(far | low)
        tm.remove_unreferenced_vertices()
        info["vertices_trimmed"] = int((far | low).sum())
    mesh = from_o3d(tm, P, C)
    return MeshResult(
        Mesh(mesh.vertices_m, orient_towards(mesh.vertices_m, mesh.faces, camera_m), mesh.vertex_colors),
        "poisson",
        None,
        info,
    )


def mesh_ball_pivoting(P, C, camera_m, opts: BallPivotingOptions) -> MeshResult:
    from .._o3d import open3d

    o3d = open3d()
    pc = o3d_cloud(P, C, camera_m)
    sp = spacing(P)
    radii = [f * sp for f in opts.radius_factors]
    tm = o3d.geometry.TriangleMesh.create_from_point_cloud_ball_pivoting(pc, o3d.utility.DoubleVector(radii))
    mesh = from_o3d(tm, P, C)
    return MeshResult(
        Mesh(mesh.vertices_m, orient_towards(mesh.vertices_m, mesh.faces, camera_m), mesh.vertex_colors),
        "ball-pivoting",
        None,
        {"radii_m": radii},
    )


def mesh_alpha_shape(P, C, camera_m, opts: AlphaShapeOptions) -> MeshResult:
    from .._o3d import open3d

    o3d = open3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    alpha = opts.alpha_factor * spacing(P)
    tm = o3d.geometry.TriangleMesh.create_from_point_cloud_alpha_shape(pc, alpha)
    mesh = from_o3d(tm, P, C)
    return MeshResult(
        Mesh(mesh.vertices_m, orient_towards(mesh.vertices_m, mesh.faces, camera_m), mesh.vertex_colors),
        "alpha-shape",
        None,
        {"alpha_m": alpha},
    )
