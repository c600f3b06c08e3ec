"""The depth's detection limit: a flat bed in surface noise must not read as a measured depth.

The flat phantom (depth 0) read a max depth of 1.09 mm — its noise's deepest dip — reported as ``ok``.
Here analytic flat disks and spherical caps get Gaussian noise along the skin normal on every vertex
(bed and skin alike), and the measurement must call the flat bed's depth undetected (and not ``ok``)
while a real depression of a few limits is detected, ``ok``, and measured to within the noise.
"""

from __future__ import annotations

import numpy as np
import pytest
from _measure_shapes import facing_pose, flat_ellipse, noisy, spherical_cap

from woundview.measure import measure_wound


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("sigma_given", [True, False])
def test_flat_noisy_disk_depth_is_not_reported_as_measured(seed, sigma_given):
    sigma = 0.0002
    sh = noisy(flat_ellipse(0.015, 0.015, spacing=0.0006, T=facing_pose(np.random.default_rng(seed))), sigma, seed)
    m = measure_wound(
        sh.mesh, sh.face_labels, head_direction=sh.head_camera, surface_sigma_m=sigma if sigma_given else None
    ).measurements
    det = m.extra["depth_detection"]
    # the noise's deepest dip over ~2000 bed vertices is ~3.5 σ: well above a plain 1.96 σ, so the
    # limit must account for the maximum over the bed (the ring term), whether or not σ is given
    assert m.max_depth_mm > 2.5 * sigma * 1e3
    assert det["limit_mm"] >= m.max_depth_mm
    assert det["detected"] is False
    assert m.quality.status != "ok"
    assert any("no measurable depth" in r for r in m.quality.reasons), m.quality.reasons


@pytest.mark.parametrize("seed", range(3))
def test_spherical_cap_above_the_limit_is_detected_and_ok(seed):
    sigma, depth = 0.0002, 0.003
    sh = noisy(spherical_cap(0.015, depth, T=facing_pose(np.random.default_rng(10 + seed))), sigma, 10 + seed)
    m = measure_wound(sh.mesh, sh.face_labels, head_direction=sh.head_camera, surface_sigma_m=sigma).measurements
    det = m.extra["depth_detection"]
    assert det["detected"] is True
    assert 2 * det["limit_mm"] < depth * 1e3  # the limit is about the noise's reach (~0.8 mm), not the depth
    assert m.quality.status == "ok", m.quality.reasons
    # the deepest vertex: the true depth plus at most the noise's reach near the bottom
    assert m.max_depth_mm == pytest.approx(depth * 1e3, abs=det["limit_mm"])


def test_limit_follows_the_noise_and_vanishes_on_an_exact_surface():
    limits = []
    for sigma in (0.0, 0.0001, 0.0003):
        sh = flat_ellipse(0.012, 0.012, spacing=0.0006, T=facing_pose(np.random.default_rng(5)))
        if sigma:
            sh = noisy(sh, sigma, 5)
        m = measure_wound(sh.mesh, sh.face_labels, head_direction=sh.head_camera).measurements
        limits.append(m.extra["depth_detection"]["limit_mm"])
        if sigma == 0.0:  # an exact flat bed: depth 0 measured exactly, no limit, status ok
            assert m.extra["depth_detection"]["detected"] is True
            assert m.quality.status == "ok", m.quality.reasons
        else:  # the limit scales with the noise (its ring term: σ_ring · Φ⁻¹(1 − α/N), Φ⁻¹ ≈ 4)
            assert 3.0 * sigma * 1e3 < limits[-1] < 5.5 * sigma * 1e3
    assert limits[0] < 1e-3 < limits[1] < limits[2]
