"""Meshing: the B-spline height field against an analytic surface, and one contract for every mesher."""

from __future__ import annotations

import numpy as np
import pytest
from _measure_shapes import DEPTH_M, bowl_cloud, bowl_z

from woundview.errors import InputError, ReconstructionError
from woundview.meshing import MESHERS, BSplineOptions, fit_bspline_height_field, mesh_points
from woundview.types import Mesh


def test_bspline_recovers_the_analytic_surface_despite_noise_and_outliers():
    P, C, bad = bowl_cloud()
    res = mesh_points(P, C, "bspline", options=BSplineOptions(knot_spacing_m=0.0015, smoothness=0.02))
    V = res.mesh.vertices_m
    err = V[:, 2] - bowl_z(V[:, 0], V[:, 1])
    # 0.3 mm noise and 2 % gross outliers: the fitted surface is within a tenth of the noise, RMS
    assert np.sqrt(np.mean(err**2)) < 0.00005
    assert np.abs(err).max() < 0.0004
    # the residual reported is the noise (not inflated by the outliers)
    assert 0.00025 < res.fit_residual_m < 0.00036
    surf = fit_bspline_height_field(P, options=BSplineOptions(knot_spacing_m=0.0015, smoothness=0.02))
    assert (surf.weights[bad] == 0).mean() > 0.85  # most outliers rejected outright
    assert (surf.weights[~bad] > 0).mean() > 0.99


def pit_z(x, y, rim=0.010, floor=0.005, depth=0.005):
    """A 5 mm deep pit with 45° walls and sharp creases at the rim (10 mm) and the floor (5 mm radius)."""
    return DEPTH_M + depth * np.clip((rim - np.hypot(x, y)) / (rim - floor), 0, 1)


def test_bspline_adaptive_smoothness_follows_a_sharp_rim():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.025, 0.025, (104_000, 2))
    xy = xy[np.hypot(*xy.T) < 0.025][:80_000]
    P = np.c_[xy, pit_z(*xy.T)] + rng.normal(0, 0.0006, (len(xy), 3))
    true_area = np.pi * 0.005**2 + np.pi * 0.015 * np.hypot(0.005, 0.005)  # floor + the cone's side

    def score(options):
        m = mesh_points(P, None, "bspline", options=options).mesh
        V = m.vertices_m
        centres = V[m.faces].mean(axis=1)
        area = m.face_areas_m2()[np.hypot(centres[:, 0], centres[:, 1]) < 0.010].sum()
        err = V[:, 2] - pit_z(V[:, 0], V[:, 1])
        rim = np.abs(np.hypot(V[:, 0], V[:, 1]) - 0.010) < 0.002
        return area / true_area - 1, np.sqrt(np.mean(err**2)), np.sqrt(np.mean(err[rim] ** 2))

    adaptive = score(BSplineOptions())
    # the earlier default, same knots (and no rim level: this compares the base level's smoothness alone)
    uniform = score(BSplineOptions(smoothness=0.1, edge_scale_m=None, rim_knot_spacing_m=None))
    # measured: adaptive area -4.7 %, RMS 0.061 mm, rim 0.134 mm; uniform -6.3 %, 0.086, 0.179 (0.6 mm noise);
    # with the rim level (the default since) -2.6 %, 0.052, 0.098
    assert -0.06 < adaptive[0] < 0.02, adaptive
    assert adaptive[1] < 0.00007 and adaptive[2] < 0.00015, adaptive
    assert abs(adaptive[0]) < abs(uniform[0]) and adaptive[1] < uniform[1] and adaptive[2] < uniform[2], (
        adaptive,
        uniform,
    )


def vertical_rim_z(x, y, radius=0.012, depth=0.006, power=0.5):
    """A 6 mm deep pit whose wall meets the skin vertically: depth · (1 − ρ²)^p (the phantom family's rim)."""
    rho2 = np.minimum((x * x + y * y) / radius**2, 1.0)
    return DEPTH_M + depth * (1.0 - rho2) ** power


def vertical_rim_area(radius=0.012, depth=0.006, power=0.5, n=4000):
    """The pit's surface area inside its rim, by the arc length of its profile (an exact surface of revolution)."""
    r = radius * (1 - np.geomspace(1e-9, 1, n)[::-1])  # dense towards the rim, where the wall is vertical
    r = np.unique(np.r_[r, radius])
    z = depth * (1 - (r / radius) ** 2) ** power
    seg = np.hypot(np.diff(r), np.diff(z))
    return float(np.sum(2 * np.pi * 0.5 * (r[1:] + r[:-1]) * seg))


def test_bspline_rim_level_follows_a_vertical_wall():
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.022, 0.022, (60_000, 2))
    xy = xy[np.hypot(*xy.T) < 0.022][:45_000]
    P = np.c_[xy, vertical_rim_z(*xy.T) + rng.normal(0, 0.0006, len(xy))]  # depth noise: along the rays
    true_area = vertical_rim_area()

    def area(options):
        res = mesh_points(P, None, "bspline", options=options)
        m = res.mesh
        c = m.vertices_m[m.faces].mean(axis=1)
        return m.face_areas_m2()[np.hypot(c[:, 0], c[:, 1]) < 0.012].sum() / true_area - 1, res.info

    with_rim, info = area(BSplineOptions())
    without, _ = area(BSplineOptions(rim_knot_spacing_m=None))
    assert info["rim_control_points"] > 0 and info["rim_knot_spacing_m"] == pytest.approx(0.0007)
    # measured: with the rim level -6.6 %, without -12.6 % (0.6 mm depth noise, 45k points; the outer 1 mm
    # of the bed holds a third of its area here, harsher than the phantoms, where it reads -1.8 vs -9.4 %)
    assert -0.09 < with_rim < 0.03, (with_rim, without)
    assert without < -0.10 and with_rim - without > 0.04, (with_rim, without)
    # the flat skin around stays flat: the rim level is zero away from the rim
    res = mesh_points(P, None, "bspline")
    # the wall's cells are split (vertices down the wall) and the mesh stays conforming: no edge has more
    # than two faces, and every edge inside the footprint has exactly two
    assert res.info["wall_cells_refined"] > 50
    F = res.mesh.faces
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert counts.max() == 2
    assert len(np.unique(F)) == res.mesh.n_vertices  # no vertex left unused
    V = res.mesh.vertices_m
    far = np.hypot(V[:, 0], V[:, 1]) > 0.016
    assert np.sqrt(np.mean((V[far, 2] - DEPTH_M) ** 2)) < 0.0001


def test_bspline_is_trimmed_to_the_data_footprint():
    P, C, _ = bowl_cloud(outliers=0.0, radius=0.03)
    keep = ~((P[:, 0] > 0.01) & (P[:, 1] > 0.01))  # a missing quadrant: no surface may be invented there
    res = mesh_points(P[keep], C[keep], "bspline")
    V = res.mesh.vertices_m
    assert np.hypot(V[:, 0], V[:, 1]).max() < 0.03 + 0.0015  # within one 1 mm footprint cell (and noise)
    assert not np.any((V[:, 0] > 0.012) & (V[:, 1] > 0.012))
    area = res.mesh.face_areas_m2().sum()
    assert 0.9 * (np.pi * 0.03**2 - 0.02**2) < area < 1.1 * np.pi * 0.03**2


@pytest.mark.parametrize("method", MESHERS + ("digs",))
def test_every_mesher_meets_the_same_contract(method):
    options = None
    if method == "digs":  # the optional extra; a tiny fit (a few seconds), its accuracy is benchmarked elsewhere
        pytest.importorskip("torch", reason="digs needs the neural extra (torch)")
        pytest.importorskip("skimage", reason="digs needs the neural extra (scikit-image)")
        from woundview.meshing import DiGSOptions

        options = DiGSOptions(
            iterations=200,
            hidden_layers=2,
            hidden_width=32,
            manifold_batch=1024,
            nonmanifold_batch=1024,
            grid_spacing_m=0.001,
        )
    P, C, _ = bowl_cloud(n=20_000, noise_m=0.0002, outliers=0.0)
    res = mesh_points(P, C, method, options=options)
    m = res.mesh
    assert isinstance(m, Mesh) and res.method == method
    assert m.n_faces > 1000 and m.vertex_colors is not None and m.vertex_colors.shape == (m.n_vertices, 3)
    # metres, in the cloud's frame: vertices stay near the data (no balloon, no scale change)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(P).query(m.vertices_m)
    assert np.percentile(d, 99) < 0.002
    assert np.hypot(m.vertices_m[:, 0], m.vertices_m[:, 1]).max() < 0.033
    # faces oriented towards the camera at the origin
    tri = m.vertices_m[m.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert (np.einsum("ij,ij->i", n, -tri.mean(axis=1)) > 0).mean() > 0.99
    # the surface is where the bowl is: median height error well under a millimetre
    c = tri.mean(axis=1)
    assert np.median(np.abs(c[:, 2] - bowl_z(c[:, 0], c[:, 1]))) < 0.0005


def test_mesher_bad_inputs():
    P, C, _ = bowl_cloud(n=1000)
    with pytest.raises(InputError, match="expected one of"):
        mesh_points(P, C, "marching-cubes")
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        mesh_points(P[:, :2], C, "bspline")
    with pytest.raises(ReconstructionError, match="need at least"):
        mesh_points(P[:5], C[:5], "bspline")
    with pytest.raises(InputError, match="colours"):
        mesh_points(P, C[:10], "bspline")
    with pytest.raises(InputError, match="options must be"):
        mesh_points(P, C, "poisson", options=BSplineOptions())


def test_cellwise_normal_equations_are_the_sparse_product():
    """meshing.bspline._NormalEquations (the B-spline fit's AᵀWA summed per knot cell) is A.T @ diag(w) @ A."""
    from woundview.meshing.bspline import (
        _add_band,
        _design,
        _knots,
        _NormalEquations,
        _rowwise_kron,
        _second_difference,
    )

    rng = np.random.default_rng(3)
    u, v = rng.uniform(-0.02, 0.03, 5000), rng.uniform(-0.01, 0.015, 5000)
    tu, tv = _knots(u.min(), u.max(), 0.002), _knots(v.min(), v.max(), 0.002)
    nu, nv = len(tu) - 4, len(tv) - 4
    A = _rowwise_kron(_design(u, tu), _design(v, tv), nv)
    w = rng.uniform(0, 1, len(u)) * (rng.random(len(u)) > 0.1)  # Tukey weights: some points out
    bw = 3 * nv + 3
    ne = _NormalEquations(A, bw)
    assert ne.ok
    from scipy import sparse

    pen = sparse.kron(_second_difference(nu), sparse.identity(nv)).tocsr()
    pen = pen.T @ pen
    dense = (A.T @ A.multiply(w[:, None])).toarray() + pen.toarray()
    ab = _add_band(ne.band(w), pen)
    back = np.zeros_like(dense)
    for k in range(bw + 1):  # upper band storage: ab[bw + i - j, j] = M[i, j]
        j = np.arange(bw - k, nu * nv)
        back[j - (bw - k), j] = ab[k, j]
    back = np.triu(back) + np.triu(back, 1).T
    np.testing.assert_allclose(back, dense, rtol=0, atol=1e-13 * np.abs(dense).max())
    assert not _NormalEquations(A[:, :-3], bw).ok  # not a full tensor-product design: the sparse path is taken
