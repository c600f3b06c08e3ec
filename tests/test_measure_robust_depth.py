"""The max depth of a reconstructed surface (issue 11): the deepest point of the smoothed depth field, its 1σ,
and the skin cap's curvature quartic — against analytic answers.

The deepest *vertex* of a noisy floor is the noise's extreme (on the family's tuning seeds it read
+0.15 … +0.71 mm); the smoothed max depth must be unbiased within a bound that follows from its definition,
and its reported 1σ must cover its error.
"""

from __future__ import annotations

import numpy as np
import pytest
from _measure_shapes import bowl_on_cylinder, facing_pose, noisy, spherical_cap

from woundview.measure import MeasurementConfig, measure_wound

R_M, DEPTH_M = 0.015, 0.005
SIGMA_M = 0.00015
# the Gaussian mean (σ = r) of a spherical floor of curvature κ sits κ·E[ρ²]/2 = κ r² below its deepest point
SPHERE_RADIUS_M = (R_M**2 + DEPTH_M**2) / (2 * DEPTH_M)
SMOOTHING_BIAS_M = MeasurementConfig().max_depth_smoothing_m ** 2 / SPHERE_RADIUS_M


def test_smoothed_max_depth_of_an_exact_cap_is_low_by_its_curvature_bias_only():
    sh = spherical_cap(R_M, DEPTH_M, spacing=0.0005, T=facing_pose(np.random.default_rng(0)))
    out = measure_wound(sh.mesh, sh.face_labels, head_direction=sh.head_camera, reconstructed=True)
    err = out.measurements.max_depth_mm / 1e3 - DEPTH_M
    assert -1.2 * SMOOTHING_BIAS_M <= err <= 1e-5  # analytic: −κ r² (0.04 mm), never deeper than the truth
    assert abs(out.geometry.deepest_vertex_m - DEPTH_M) < 1e-5  # the deepest vertex of an exact mesh is exact


def test_smoothed_max_depth_of_a_noisy_cap_is_unbiased_and_its_sigma_covers():
    errs, raw, covered = [], [], 0
    seeds = range(4)
    for seed in seeds:
        sh = noisy(
            spherical_cap(R_M, DEPTH_M, spacing=0.0005, T=facing_pose(np.random.default_rng(seed))), SIGMA_M, seed
        )
        out = measure_wound(
            sh.mesh, sh.face_labels, head_direction=sh.head_camera, surface_sigma_m=SIGMA_M, reconstructed=True
        )
        m = out.measurements
        e = m.max_depth_mm - DEPTH_M * 1e3
        errs.append(e)
        raw.append(out.geometry.deepest_vertex_m * 1e3 - DEPTH_M * 1e3)
        covered += abs(e) <= 2 * m.uncertainty["max_depth_mm"]
        # the floor's roughness is the vertex noise (white here), to within a third
        assert out.geometry.floor_roughness_m == pytest.approx(SIGMA_M, rel=0.35)
    # the deepest vertex: the noise's extreme over a few hundred floor vertices, ≥ 1.5σ high every time
    assert min(raw) > 1.5 * SIGMA_M * 1e3
    # the smoothed one: its noise averages over ~50 vertices, its bias is the curvature's (−0.04 mm)
    assert abs(np.mean(errs) + SMOOTHING_BIAS_M * 1e3) < 0.05
    assert max(abs(e) for e in errs) < 0.12
    assert covered == len(seeds)


def test_max_depth_is_held_to_its_own_two_sigma():
    # a rough floor (σ 0.3 mm): its 2σ exceeds the 0.5 mm tolerance, so the max depth is not vouched for
    sh = noisy(spherical_cap(R_M, DEPTH_M, spacing=0.0005, T=facing_pose(np.random.default_rng(3))), 0.0003, 3)
    m = measure_wound(
        sh.mesh, sh.face_labels, head_direction=sh.head_camera, surface_sigma_m=0.0003, reconstructed=True
    ).measurements
    assert 2 * m.uncertainty["max_depth_mm"] > 0.5
    assert m.quality.status_of("max_depth_mm") == "low_confidence"
    assert any(r.startswith("max_depth_mm: its 2σ") for r in m.quality.by_measure["max_depth_mm"].reasons)


def test_curvature_quartic_puts_a_quadratic_cap_at_the_limbs_level():
    limb_radius_m = 0.05
    # a 4 mm paraboloid bowl (radius 20 mm) on a limb: a quadratic cap fitted to the ring around it is
    # extrapolated across the hole and sits ≈ a²b²/(8R³) above the skin (a, b the ring's radii: 0.2-0.5 mm
    # here); with the curvature's own quartic term the cap follows a cylinder to 4th order
    sh = bowl_on_cylinder(0.02, 0.004, limb_radius_m, spacing=0.0006, T=facing_pose(np.random.default_rng(1)))
    errs = {}
    for quartic in (False, True):
        cfg = MeasurementConfig(cap_degree=2, curvature_quartic=quartic, max_depth_smoothing_m=0.0)
        m = measure_wound(
            sh.mesh, sh.face_labels, head_direction=sh.head_camera, config=cfg, reconstructed=True
        ).measurements
        errs[quartic] = m.max_depth_mm - 4.0
    assert errs[False] > 0.1  # the plain quadratic's level error (analytic ≈ +0.1 … +0.5 mm)
    assert abs(errs[True]) < 0.25 * errs[False] and abs(errs[True]) < 0.05
