"""The box's ends and the volume's 1σ (issue 11, session 6) against analytic answers.

* the box length's and width's correction: the tips' loss s² · 2E/F² (the tip radius F²/(2E) of an ellipse,
  an average of scale s cut at one half pulls a convex end in by s²/(2ρ)) less the ripple's reach; its 1σ;
* on a thin ellipse seen by four analytic keyframes (the real transfer, then the measurement) the corrected box
  length is nearer the truth than the surface's, and the box is held to its tolerance by its whole 2σ;
* the volume's model term is the skin cap's level (the ring's residual RMS) times the projected area.
"""

from __future__ import annotations

import numpy as np
import pytest
from _measure_shapes import (
    THIN_DIST,
    THIN_K,
    THIN_THETA,
    facing_pose,
    flat_ellipse,
    grid_mesh,
    look_at_plane,
    noisy,
    spherical_cap,
    thin_ellipse_inside,
    thin_ellipse_view,
)

from woundview.measure import box_extent_correction, measure_wound
from woundview.measure.corrections import (
    BOX_RIPPLE_OFFSET_MM,
    BOX_TIP_SCALE_MM2,
    correct_box,
    correct_perimeter,
    perimeter_correction,
)
from woundview.measure.uncertainty import BOX_RIPPLE_SIGMA_MM, BOX_TIP_SIGMA_FRACTION
from woundview.transfer import TransferConfig, transfer_labels


def test_box_correction_is_the_documented_formula():
    s2 = BOX_TIP_SCALE_MM2
    # a 20 × 8 mm box: both tips lose s² · 2 · 20 / 64 (ρ = 1.6 mm, blunter than s), the ripple's 0.3 mm comes off
    corr, tip = box_extent_correction(20.0, 8.0)
    assert tip == pytest.approx(s2 * 40.0 / 64.0, rel=1e-12)
    assert corr == pytest.approx(tip - BOX_RIPPLE_OFFSET_MM, rel=1e-12)
    # a 30 mm disk: its ends are blunt (ρ = 15 mm), the ripple's reach dominates: the box reads long, comes down
    corr, tip = box_extent_correction(30.0, 30.0)
    assert tip == pytest.approx(s2 * 2.0 / 30.0, rel=1e-12) and corr < 0
    # the across side of an elongated box (its flanks, ρ = L²/(2W)): hardly any loss
    assert box_extent_correction(6.0, 20.0)[1] == pytest.approx(s2 * 12.0 / 400.0, rel=1e-12)
    # a tip sharper than the averages' scale s (ρ = F²/(2E) < s): the loss is s, whatever the tip
    s = np.sqrt(s2)
    assert box_extent_correction(20.0, 4.0)[1] == pytest.approx(s, rel=1e-12)
    assert box_extent_correction(20.0, 0.0)[1] == pytest.approx(s, rel=1e-12)
    # the two forms meet at ρ = s
    F = np.sqrt(2.0 * 20.0 * s)
    assert box_extent_correction(20.0, F)[1] == pytest.approx(s, rel=1e-9)


def test_box_correction_and_its_sigma_enter_a_reconstructed_measurement():
    sh = flat_ellipse(0.012, 0.004, spacing=0.0005, T=facing_pose(np.random.default_rng(2)))
    exact = measure_wound(sh.mesh, sh.face_labels, head_direction=sh.head_camera).measurements
    rec = measure_wound(sh.mesh, sh.face_labels, head_direction=sh.head_camera, reconstructed=True).measurements
    bc = rec.extra["box_correction"]
    for k, other in (("box_length_mm", "box_width_mm"), ("box_width_mm", "box_length_mm")):
        surface = bc[k]["surface_mm"]
        corr, tip = box_extent_correction(surface, bc[other]["surface_mm"])
        assert getattr(rec, k) == pytest.approx(surface + corr, abs=1e-3)  # stored to 4 decimals
        assert bc[k]["tip_loss_mm"] == pytest.approx(tip, abs=1e-4)
        model = rec.extra["uncertainty_terms"]["model"][k]
        assert model == pytest.approx(np.hypot(BOX_TIP_SIGMA_FRACTION * tip, BOX_RIPPLE_SIGMA_MM), abs=1e-4)
    # a conforming mesh's own box is exact (24 × 8 mm): the reconstructed one moved by the correction only
    assert exact.box_length_mm == pytest.approx(24.0, abs=0.05) and "box_correction" not in exact.extra


K, DIST, THETA = THIN_K, THIN_DIST, THIN_THETA
_inside, _look_at, _view = thin_ellipse_inside, look_at_plane, thin_ellipse_view


def test_thin_ellipse_box_length_corrected_toward_truth_and_covered_by_its_2sigma():
    eyes = [np.zeros(3)] + [np.array([0.04 * np.cos(a), 0.04 * np.sin(a), 0.01]) for a in (0.4, 2.5, 4.6)]
    views = [_view(_look_at(e), i) for i, e in enumerate(eyes)]
    T = np.eye(4)
    T[:3, 3] = [0, 0, DIST]
    before, after = [], []
    for seed in range(2):
        mesh = grid_mesh(0.015, 0.0005, T=T, jitter=0.3, rng=np.random.default_rng(seed))[0]
        tr = transfer_labels(mesh, views, K, config=TransferConfig())
        m = measure_wound(mesh, tr.labels, transfer=tr, head_direction="image-up", reconstructed=True).measurements
        bc = m.extra["box_correction"]["box_length_mm"]
        before.append(bc["surface_mm"] - 16.0)
        after.append(m.box_length_mm - 16.0)
        # the tip is sharper than the averages (ρ = 0.5 mm): the loss is put back at its cap, s
        assert bc["tip_loss_mm"] == pytest.approx(np.sqrt(BOX_TIP_SCALE_MM2), rel=1e-3)
        sig = m.uncertainty["box_length_mm"]
        assert abs(after[-1]) <= 2 * sig  # the 1σ covers what is left
        if m.quality.by_measure["box_length_mm"].status == "ok":  # vouched for only within its tolerance
            assert 2 * sig <= 1.0 and abs(after[-1]) <= 1.0
    # the surface's box is short (the averages ate the tips: −0.6 … −0.9 mm); the correction brings it to
    # within 0.3 mm (−0.11, +0.17)
    assert np.mean(before) < -0.5, before
    assert max(abs(a) for a in after) < 0.3 and max(abs(a) for a in after) < 0.5 * abs(np.mean(before)), (before, after)


def test_round_wound_box_is_vouched_for_when_its_2sigma_fits():
    # a 30 mm spherical cap, smooth: tip loss 0.08 mm, 1σ ≈ hypot(0.024, 0.1, the edge's quantisation) → ok
    sh = spherical_cap(0.015, 0.003, spacing=0.0005, T=facing_pose(np.random.default_rng(4)))
    m = measure_wound(sh.mesh, sh.face_labels, head_direction=sh.head_camera, reconstructed=True).measurements
    for k in ("box_length_mm", "box_width_mm"):
        assert 2 * m.uncertainty[k] <= 1.0, (k, m.uncertainty[k])
        assert m.quality.by_measure[k].status == "ok", m.quality.by_measure[k]
    assert m.box_length_mm == pytest.approx(
        m.extra["box_correction"]["box_length_mm"]["surface_mm"]
        - BOX_RIPPLE_OFFSET_MM
        + m.extra["box_correction"]["box_length_mm"]["tip_loss_mm"],
        abs=2e-4,
    )


def test_volume_model_sigma_is_the_cap_level_times_the_projected_area():
    # noise on the skin ring: its residual RMS is the cap's level 1σ, and the volume's model term is that × the
    # projected area (≈ π R² on a facing cap), whatever the wound's depth
    for depth in (0.002, 0.008):
        sh = noisy(spherical_cap(0.015, depth, spacing=0.0006, T=facing_pose(np.random.default_rng(5))), 0.0002, 5)
        m = measure_wound(sh.mesh, sh.face_labels, head_direction=sh.head_camera, reconstructed=True).measurements
        rms = m.extra["skin_cap"]["residual_rms_mm"]
        assert 0.1 < rms < 0.3  # the 0.2 mm noise, seen by the ring
        model = m.extra["uncertainty_terms"]["model"]["volume_mm3"]
        proj = np.pi * 15.0**2
        assert model == pytest.approx(proj * rms, rel=0.05), (model, proj * rms)
    # an exact surface: no level error, no model term
    sh = spherical_cap(0.015, 0.004, spacing=0.0006, T=facing_pose(np.random.default_rng(6)))
    m = measure_wound(sh.mesh, sh.face_labels, head_direction=sh.head_camera, reconstructed=True).measurements
    assert m.extra["uncertainty_terms"]["model"]["volume_mm3"] < 0.02 * m.volume_mm3


def test_perimeter_correction_is_the_documented_formula():
    # 2.05 × the tips' losses of both extents − 0.0084 × P (session 8)
    assert perimeter_correction(100.0, 1.0) == pytest.approx(2.05 - 0.84, rel=1e-12)
    assert perimeter_correction(50.0, 0.0) == pytest.approx(-0.42, rel=1e-12)
    vals = {"perimeter_mm": 40.0, "box_length_mm": 20.0, "box_width_mm": 4.0}
    tips = correct_box(dict(vals))
    correct_perimeter(vals, tips)
    assert vals["perimeter_mm"] == pytest.approx(
        40.0 + 2.05 * (tips["box_length_mm"] + tips["box_width_mm"]) - 0.0084 * 40.0, rel=1e-12
    )


def test_thin_ellipse_perimeter_corrected_toward_truth_and_covered_by_its_2sigma():
    # the 16 × 4 mm ellipse seen by four analytic keyframes: the averages eat its tips, so the surface's perimeter
    # reads short of Ramanujan's 34.31 mm; the correction from the box's tip losses brings it nearer, within 2σ
    eyes = [np.zeros(3)] + [np.array([0.04 * np.cos(a), 0.04 * np.sin(a), 0.01]) for a in (0.4, 2.5, 4.6)]
    views = [_view(_look_at(e), i) for i, e in enumerate(eyes)]
    T = np.eye(4)
    T[:3, 3] = [0, 0, DIST]
    a, b = 8.0, 2.0
    truth = np.pi * (3 * (a + b) - np.sqrt((3 * a + b) * (a + 3 * b)))
    before, after = [], []
    for seed in range(3):
        mesh = grid_mesh(0.015, 0.0005, T=T, jitter=0.3, rng=np.random.default_rng(seed))[0]
        tr = transfer_labels(mesh, views, K, config=TransferConfig())
        m = measure_wound(mesh, tr.labels, transfer=tr, head_direction="image-up", reconstructed=True).measurements
        pc = m.extra["perimeter_correction"]
        assert m.perimeter_mm == pytest.approx(pc["surface_mm"] + pc["added_mm"], abs=1e-3)
        before.append(pc["surface_mm"] - truth)
        after.append(m.perimeter_mm - truth)
        assert abs(after[-1]) <= 2 * m.uncertainty["perimeter_mm"], (after, m.uncertainty["perimeter_mm"])
    assert np.mean(before) < -0.5, before  # the tips' loss (−0.8 … −1.5 mm here)
    assert np.mean(np.abs(after)) < np.mean(np.abs(before)), (before, after)
