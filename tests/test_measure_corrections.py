"""The reconstructed surface's corrections and 1σ terms (issue 11, session 5) against analytic answers.

* the rim correction of the area: 0.4 × perimeter × (raw rim drop − 0.15 × max depth − 0.1 mm), its 1σ 0.3 of it;
* the outline's coherent offset in the area's 1σ (0.075 mm × perimeter);
* the max depth's size correction on the pipeline's B-spline surface (0.1 mm × ln(area / 300 mm²)), half of
  it in its 1σ (the volume's 1σ takes the cap's level instead since session 6);
* a bed narrower than 8 mm: its depths not vouched for (session 7);
* the box depth: the deepest vertex's excursion taken off, the max depth's 1σ (session 6); without the max
  depth's smoothing, not vouched for when the max depth is not.
"""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest
from _measure_shapes import facing_pose, flat_ellipse, noisy, spherical_cap

from woundview.measure import max_depth_size_bias, measure_wound, rim_area_correction
from woundview.measure.config import MeasurementConfig
from woundview.measure.quality import number_tolerance
from woundview.measure.uncertainty import (
    BOX_DEPTH_OWN_SIGMA_MM,
    HIDDEN_RELIEF_SIGMA_FRACTION,
    OUTLINE_OFFSET_SIGMA_M,
    hidden_relief_sigma,
)
from woundview.types import Mesh

R_M, DEPTH_M = 0.015, 0.005


def _cap(seed: int = 0):
    return spherical_cap(R_M, DEPTH_M, spacing=0.0005, T=facing_pose(np.random.default_rng(seed)))


def test_rim_correction_is_the_documented_formula():
    # P 100 mm, D 2 mm, drop 0.8 mm: 0.4 · 100 · (0.8 − 0.3 − 0.1) = 16 mm², σ 0.3 · 16 = 4.8 mm²
    corr, sig = rim_area_correction(100.0, 2.0, 0.0008)
    assert corr == pytest.approx(16.0, rel=1e-12) and sig == pytest.approx(4.8, rel=1e-12)
    # a drop that a sloped wall or noise alone explains adds nothing
    assert rim_area_correction(100.0, 10.0, 0.0012) == (0.0, 0.0)
    assert rim_area_correction(100.0, 0.0, 0.00009) == (0.0, 0.0)
    # no raw drop at hand: nothing added, the 1σ of a drop of half the depth (0.4 · 100 · (1.0 − 0.3 − 0.1))
    corr, sig = rim_area_correction(100.0, 2.0, None)
    assert corr == 0.0 and sig == pytest.approx(24.0, rel=1e-12)


def test_reconstructed_area_takes_the_rim_correction_and_its_sigma():
    sh = _cap()
    exact = measure_wound(sh.mesh, sh.face_labels, head_direction=sh.head_camera).measurements
    out = measure_wound(sh.mesh, sh.face_labels, head_direction=sh.head_camera, reconstructed=True, rim_drop_m=0.003)
    m = out.measurements
    rc = m.extra["rim_correction"]
    # the rim correction takes the surface's own perimeter (before the perimeter's correction, session 8)
    corr, sig = rim_area_correction(m.extra["perimeter_correction"]["surface_mm"], m.max_depth_mm, 0.003)
    assert corr > 10.0  # a 3 mm drop at the rim of a 5 mm deep, 30 mm wide cap: a real correction
    assert rc["added_mm2"] == pytest.approx(corr, abs=1e-3)
    assert m.area_mm2 == pytest.approx(rc["surface_area_mm2"] + corr, abs=1e-3)
    assert rc["surface_area_mm2"] == pytest.approx(exact.area_mm2, abs=1e-3)  # the mesh's own area (4 decimals)
    model = m.extra["uncertainty_terms"]["model"]["area_mm2"]
    # the model term holds the correction's σ and the outline's offset (0.075 mm × P), in quadrature with more
    assert model >= np.hypot(sig, OUTLINE_OFFSET_SIGMA_M * 1e3 * m.perimeter_mm) - 1e-6
    assert m.uncertainty["area_mm2"] >= model
    # an exact mesh (not reconstructed) is never corrected
    assert "rim_correction" not in exact.extra


def test_max_depth_size_correction_applies_to_the_bspline_surface_only():
    sh = _cap()
    plain = measure_wound(sh.mesh, sh.face_labels, head_direction=sh.head_camera, reconstructed=True).measurements
    bs = measure_wound(
        sh.mesh, sh.face_labels, head_direction=sh.head_camera, reconstructed=True, bspline_surface=True
    ).measurements
    b = max_depth_size_bias(bs.area_mm2)
    assert b == pytest.approx(0.1 * np.log(bs.area_mm2 / 300.0), rel=1e-12) and b > 0.05
    assert bs.max_depth_mm == pytest.approx(plain.max_depth_mm - b, abs=1e-9)
    assert bs.extra["max_depth_correction"]["subtracted_mm"] == pytest.approx(b, abs=1e-4)
    assert "max_depth_correction" not in plain.extra
    model = bs.extra["uncertainty_terms"]["model"]
    assert model["max_depth_mm"] == pytest.approx(0.5 * b, abs=1e-6)  # stored to 6 decimals
    assert bs.uncertainty["max_depth_mm"] > plain.uncertainty["max_depth_mm"]
    # the volume's model term is the cap's level (session 6, tests/test_measure_box_volume_sigma.py), not the size
    # correction counted again: the same on either surface
    assert model["volume_mm3"] == pytest.approx(plain.extra["uncertainty_terms"]["model"]["volume_mm3"], abs=1e-6)
    # no bias under 300 mm²
    assert max_depth_size_bias(299.0) == 0.0 and max_depth_size_bias(0.0) == 0.0


def test_box_depth_takes_the_deepest_vertex_excursion_off_and_shares_the_max_depths_sigma():
    # a rough floor (σ 0.4 mm): the box's bottom is the deepest noisy vertex, deeper than the smoothed floor by the
    # noise's extreme; the correction takes that excursion off (session 6) and the box depth is held to its own
    # 2σ, which holds the max depth's 1σ (the cap's level and the floor's roughness)
    # (the noise on the floor only, deeper than 1 mm: the box's top, the rim, stays where it is)
    before, after = [], []
    for seed in (3, 4, 5):
        sh = _cap(seed)
        exact = measure_wound(sh.mesh, sh.face_labels, head_direction=sh.head_camera).measurements
        T = sh.T_camera_local
        z = ((sh.mesh.vertices_m - T[:3, 3]) @ T[:3, :3])[:, 2]
        n = np.random.default_rng(seed).normal(0.0, 0.0004, len(z)) * (z < -0.001)
        rough = replace(sh, mesh=Mesh(sh.mesh.vertices_m + n[:, None] * T[:3, 2], sh.mesh.faces))
        m = measure_wound(
            rough.mesh, rough.face_labels, head_direction=rough.head_camera, surface_sigma_m=0.0004, reconstructed=True
        ).measurements
        bc = m.extra["box_correction"]["box_depth_mm"]
        smoothed = m.max_depth_mm
        deepest = m.extra["bed"]["deepest_vertex_mm"]
        assert bc["added_mm"] == pytest.approx(-(deepest - smoothed), abs=2e-4)  # no size correction here
        assert m.box_depth_mm == pytest.approx(bc["surface_mm"] + bc["added_mm"], abs=2e-4)
        before.append(bc["surface_mm"] - exact.box_depth_mm)
        after.append(m.box_depth_mm - exact.box_depth_mm)
        assert m.uncertainty["box_depth_mm"] >= m.uncertainty["max_depth_mm"] - 1e-9
        # its propagated 1σ: the max depth's (cap level, floor), the outline's placement, the box's own 0.2 mm
        prop = m.extra["uncertainty_terms"]["propagated"]
        sb = m.extra["bed"]["median_edge_mm"] / np.sqrt(12.0)
        assert prop["box_depth_mm"] == pytest.approx(
            np.sqrt(prop["max_depth_mm"] ** 2 + sb**2 + BOX_DEPTH_OWN_SIGMA_MM**2), abs=2e-4
        )
        st = m.quality.by_measure["box_depth_mm"]
        # held to its own 2σ: the rule fires exactly when 2σ exceeds the 1 mm tolerance
        assert (2 * m.uncertainty["box_depth_mm"] > 1.0) == any(
            r.startswith("box_depth_mm: its 2σ") for r in st.reasons
        ), (m.uncertainty, st.reasons)
        if st.status == "ok":
            assert abs(after[-1]) <= 1.0
        assert not any("deepest point, whose" in r for r in st.reasons)  # the inherited rule is gone here
    # the noise's extreme (≈ 3σ of 0.4 mm over the floor) read the box deep; corrected, it is near the exact box
    # (within the smoothed floor's own error: a few tenths of the noise)
    assert np.mean(before) > 0.7, before
    assert abs(np.mean(after)) < 0.3 * np.mean(before), (before, after)


def test_box_depth_is_not_vouched_for_when_the_max_depth_is_not_without_smoothing():
    # without the max depth's smoothing (no excursion measured) the box depth keeps the old rule: not vouched for
    # when the max depth is not (the box's thickness reaches down to the same deepest point)
    rough = noisy(_cap(3), 0.0004, 3)
    cfg = replace(MeasurementConfig(), max_depth_smoothing_m=0.0)
    m = measure_wound(
        rough.mesh,
        rough.face_labels,
        head_direction=rough.head_camera,
        surface_sigma_m=0.0004,
        reconstructed=True,
        config=cfg,
    ).measurements
    by = m.quality.by_measure
    assert by["max_depth_mm"].status == "low_confidence"
    assert by["box_depth_mm"].status == "low_confidence"
    assert any("deepest point" in r for r in by["box_depth_mm"].reasons)
    assert "box_depth_mm" not in m.extra.get("box_correction", {})
    smooth = _cap(1)
    m = measure_wound(
        smooth.mesh, smooth.face_labels, head_direction=smooth.head_camera, reconstructed=True, bspline_surface=True
    ).measurements
    by = m.quality.by_measure
    assert by["max_depth_mm"].status == "ok"
    assert by["box_depth_mm"].status == "ok"


def test_a_bed_narrower_than_the_surface_resolves_has_no_vouched_for_depth():
    # a 6 mm wide, 1.5 mm deep cap on the B-spline surface: its area, depths, volume and box depth are low
    # confidence with the reason; a 30 mm cap (the same code path) has no such reason, nor has the perimeter
    narrow = spherical_cap(0.003, 0.0015, spacing=0.0003, T=facing_pose(np.random.default_rng(2)))
    wide = _cap(2)
    reason = "mm across, fewer than 8 mm"
    for sh, is_narrow in ((narrow, True), (wide, False)):
        m = measure_wound(
            sh.mesh, sh.face_labels, head_direction=sh.head_camera, reconstructed=True, bspline_surface=True
        ).measurements
        by = m.quality.by_measure
        for k in ("max_depth_mm", "mean_depth_mm", "volume_mm3", "box_depth_mm"):
            assert any(reason in r for r in by[k].reasons) == is_narrow, (k, by[k].reasons)
            if is_narrow:
                assert by[k].status == "low_confidence"
        # the area is the walls' surface: not vouched for either (session 8); the perimeter lies on the skin
        assert any(reason in r for r in by["area_mm2"].reasons) == is_narrow, by["area_mm2"].reasons
        assert not any(reason in r for r in by["perimeter_mm"].reasons)
        if is_narrow:  # the app shows it in a nurse's words (ui/words.py), from the very reason written
            from woundview.ui.words import plain_reason

            (r,) = [r for r in by["max_depth_mm"].reasons if reason in r]
            assert plain_reason(r).startswith("The wound is too narrow")
    # on an exact surface, or another mesher's (not the B-spline's), the rule does not apply
    for kw in ({}, {"reconstructed": True, "bspline_surface": False}):
        m = measure_wound(narrow.mesh, narrow.face_labels, head_direction=narrow.head_camera, **kw).measurements
        assert not any(reason in r for r in m.quality.by_measure["max_depth_mm"].reasons), kw


def test_hidden_relief_is_the_documented_formula_and_the_bowls_excess():
    # a 10 × 3 mm box, 26 mm², limit 1.34 mm: ε = ½ · 1.34² · (1/5² + 1/1.5²), 1σ = √(1/5 − 1/9) · ε · 26 mm²
    eps = 0.5 * 1.34**2 * (1 / 25 + 1 / 2.25)
    vals = {"box_length_mm": 10.0, "box_width_mm": 3.0, "area_mm2": 26.0}
    assert hidden_relief_sigma(vals, 1.34) == pytest.approx(np.sqrt(1 / 5 - 1 / 9) * eps * 26.0, rel=1e-12)
    assert hidden_relief_sigma(vals, 0.0) == 0.0
    # capped: a depth far beyond the bed's size cannot more than double the surface in this term
    assert hidden_relief_sigma(vals, 50.0) == pytest.approx(HIDDEN_RELIEF_SIGMA_FRACTION * 26.0, rel=1e-12)
    # the fraction is the spread of the shortfall ∝ D² when D is uniform on [0, L]
    u = np.linspace(0.0, 1.0, 200001)
    assert np.std(u**2) == pytest.approx(HIDDEN_RELIEF_SIGMA_FRACTION, rel=1e-4)
    # ε is the surface an elliptic paraboloid bowl z = D (1 − x²/a² − y²/b²) adds to its opening (small slopes)
    a, b, D = 5.0, 1.5, 0.2
    r, t = np.meshgrid(np.linspace(0, 1, 801), np.linspace(0, 2 * np.pi, 801), indexing="ij")
    gx, gy = -2 * D * r * np.cos(t) / a, -2 * D * r * np.sin(t) / b  # the gradient at (a r cos t, b r sin t)
    f = np.sqrt(1 + gx**2 + gy**2) * a * b * r  # the surface element over dr dt
    area = np.trapezoid(np.trapezoid(f, t[0], axis=1), r[:, 0])
    assert area / (np.pi * a * b) - 1 == pytest.approx(0.5 * D**2 * (1 / a**2 + 1 / b**2), rel=0.03)


def test_a_narrow_bed_of_undetected_depth_has_no_vouched_for_area():
    # a 3 mm wide flat bed in 0.3 mm surface noise: its depth is below the detection limit, and a bed that narrow
    # as deep as the limit would have far more surface, so its area is not ok, with the reason in plain words; a
    # 30 mm bed in the same noise hides too little surface for the rule, and an exact surface has no limit at all
    from woundview.ui.words import plain_reason

    reason = "area_mm2: the bed's depth is below the detection limit"
    T = facing_pose(np.random.default_rng(3))
    narrow = noisy(_flat(0.005, 0.0015, T), 0.0003, 3)
    wide = noisy(_flat(0.015, 0.015, T), 0.0003, 3)
    for sh, is_narrow in ((narrow, True), (wide, False)):
        m = measure_wound(
            sh.mesh,
            sh.face_labels,
            head_direction=sh.head_camera,
            reconstructed=True,
            bspline_surface=True,
            surface_sigma_m=0.0003,
        ).measurements
        det = m.extra["depth_detection"]
        assert det["detected"] is False
        tol = number_tolerance("area_mm2", {"area_mm2": m.area_mm2, "perimeter_mm": m.perimeter_mm})
        by = m.quality.by_measure["area_mm2"]
        assert any(r.startswith(reason) for r in by.reasons) == is_narrow, by.reasons
        assert (2 * det["hidden_relief_area_sigma_mm2"] > tol) == is_narrow
        assert m.extra["uncertainty_terms"]["model"]["area_mm2"] >= det["hidden_relief_area_sigma_mm2"] - 1e-4
        if is_narrow:
            assert by.status == "low_confidence"
            (r,) = [r for r in by.reasons if r.startswith(reason)]
            assert plain_reason(r).startswith("The wound is too narrow or shallow")
            # its figure is the bowl's added surface ε(L) at the measured box and limit, in per cent
            eps = 0.5 * det["limit_mm"] ** 2 * (4 / m.box_length_mm**2 + 4 / m.box_width_mm**2)
            assert int(re.search(r"up to (\d+) % more surface", r).group(1)) == pytest.approx(100 * min(eps, 1), abs=1)
            assert not any(r.startswith(reason) for r in m.quality.by_measure["perimeter_mm"].reasons)
        # the box depth: a bed this wide reads it from its smoothed floor and holds it to its own 2σ; the narrow
        # one keeps it under the detection limit's rule (session 8), as does another mesher's surface
        depth_rule = [r for r in m.quality.by_measure["box_depth_mm"].reasons if r.startswith("no measurable depth")]
        assert bool(depth_rule) == is_narrow, m.quality.by_measure["box_depth_mm"].reasons
        assert ("box_depth_mm" in det["applies_to"]) == is_narrow
    other = measure_wound(
        wide.mesh,
        wide.face_labels,
        head_direction=wide.head_camera,
        reconstructed=True,
        bspline_surface=False,
        surface_sigma_m=0.0003,
    ).measurements
    assert any(r.startswith("no measurable depth") for r in other.quality.by_measure["box_depth_mm"].reasons)
    exact = measure_wound(narrow.mesh, narrow.face_labels, head_direction=narrow.head_camera).measurements
    assert not any(r.startswith(reason) for r in exact.quality.reasons)


def _flat(a, b, T):
    return flat_ellipse(a, b, spacing=0.0004, T=T)
