"""The segmentation model's edge band → the outline numbers' 1σ (woundview.seg_uncertainty)."""

import math

import numpy as np
import pytest
from scipy.special import expit

from woundview import seg_uncertainty as su


def _disk(R=40.0, s=2.0, size=160):
    y, x = np.mgrid[:size, :size]
    r = np.hypot(x - size / 2 + 0.5, y - size / 2 + 0.5)
    p = expit((R - r) / s)  # the logistic, without exp's overflow far outside
    return p > 0.5, p.astype(np.float32)


def test_band_width_of_a_logistic_edge():
    # p = σ((R − r)/s): 0.25 < p < 0.75 where |R − r| < s·ln 3, a ring 2·s·ln 3 wide
    m, p = _disk(R=40.0, s=2.0)
    e = su.edge_statistics(m, p, threshold=0.5)
    assert e["band_px"] == pytest.approx(2 * 2.0 * math.log(3), rel=0.06)
    assert e["radius_px"] == pytest.approx(40.0, rel=0.01)
    assert e["perimeter_px"] == pytest.approx(2 * math.pi * 40, rel=0.08)
    # a sharper edge: a narrower band
    assert su.edge_statistics(*_disk(R=40.0, s=0.5), threshold=0.5)["band_px"] < 0.35 * e["band_px"]


def test_no_probability_or_no_wound_gives_no_term():
    m, p = _disk()
    assert su.edge_statistics(m, None) is None
    assert su.edge_statistics(np.zeros_like(m), p) is None
    assert su.outline_sigma({"area_mm2": 100.0, "perimeter_mm": 35.0}, None) == {}


def test_outline_sigma_is_a_uniform_offset_of_a_circle():
    # a circle of radius 10 mm seen 40 px wide in radius, band 3 px: the edge's 1σ is
    # scale·√((2·3)² + 1)/√12 px, i.e. that / 40 px · 10 mm
    R = 10.0
    vals = {"area_mm2": math.pi * R**2, "perimeter_mm": 2 * math.pi * R, "mean_depth_mm": 2.0}
    s = su.outline_sigma(vals, {"band_px": 3.0, "radius_px": 40.0})
    d = su.EDGE_RAMP_SCALE * math.sqrt(37.0) / math.sqrt(12.0) / 40.0 * R
    # area of a circle grown by δ: d(πR²) = 2πR·δ; perimeter 2π·δ; diameters 2δ; volume P·δ·mean depth
    assert s["area_mm2"] == pytest.approx(2 * math.pi * R * d)
    assert s["perimeter_mm"] == pytest.approx(2 * math.pi * d)
    assert s["length_mm"] == pytest.approx(2 * d) and s["box_width_mm"] == pytest.approx(2 * d)
    assert s["volume_mm3"] == pytest.approx(2 * math.pi * R * d * 2.0)
    assert "max_depth_mm" not in s  # the deepest point lies inside the bed


def test_edge_sigma_of_a_logistic_disc_is_its_ramp():
    # p = σ((R − r)/s) on a disc: the band is 2·s·ln 3 wide, the ramp twice that; a true edge uniform in
    # the ramp (and the pixel grid's 1/√12) gives the 1σ offset; the area's σ carries it to mm² through the
    # perimeter, checked against a disc grown by that offset (to first order: 2πR·δ)
    R_px, s_ = 40.0, 2.0
    e = su.edge_statistics(*_disk(R=R_px, s=s_), threshold=0.5)
    ramp = 2 * (2 * s_ * math.log(3))
    want_px = su.EDGE_RAMP_SCALE * math.sqrt(ramp**2 + 1) / math.sqrt(12)
    assert su.edge_offset_px(e) == pytest.approx(want_px, rel=0.06)
    mm_per_px = 0.25
    Rm = R_px * mm_per_px
    vals = {"area_mm2": math.pi * Rm**2, "perimeter_mm": 2 * math.pi * Rm}
    sig = su.outline_sigma(vals, e)
    grown = 2 * math.pi * Rm * want_px * mm_per_px
    assert sig["area_mm2"] == pytest.approx(grown, rel=0.08)
    # a sharp edge: only the pixel grid's share is left
    sharp = su.edge_statistics(*_disk(R=R_px, s=0.05), threshold=0.5)
    assert su.edge_offset_px(sharp) == pytest.approx(su.EDGE_RAMP_SCALE / math.sqrt(12), rel=0.35)


def test_median_edge_picks_the_median_keyframe():
    st = {1: {"relative_band": 0.3}, 2: None, 3: {"relative_band": 0.1}, 4: {"relative_band": 0.2}}
    assert su.median_edge(st)["relative_band"] == 0.2
    assert su.median_edge({1: None}) is None


def test_the_mask_edges_sigma_is_judged_with_the_area():
    """A model mask whose edge could move the area past its tolerance does not leave the area ok; a sharp edge on
    a wound many pixels across does (issue 12: the rule keeps its purpose, measured per capture)."""
    from _measure_shapes import facing_pose, flat_ellipse

    from woundview.measure import measure_wound, number_tolerance

    sh = flat_ellipse(0.015, 0.010, spacing=0.0005, T=facing_pose(np.random.default_rng(3)))

    def run(edge):
        return measure_wound(
            sh.mesh, sh.face_labels, head_direction=sh.head_camera, reconstructed=True, segmentation_edge=edge
        ).measurements

    given = run(None)  # given masks: no edge term
    assert given.quality.by_measure["area_mm2"].status == "ok"
    sharp = run({"band_px": 0.0, "radius_px": 400.0})
    blurred = run({"band_px": 2.0, "radius_px": 30.0})
    tol = number_tolerance("area_mm2", {"area_mm2": blurred.area_mm2, "perimeter_mm": blurred.perimeter_mm})
    for m in (sharp, blurred):
        assert m.area_mm2 == given.area_mm2  # the edge changes the 1σ and the verdict, never the number
    s_sharp = sharp.extra["uncertainty_terms"]["segmentation"]["area_mm2"]
    s_blur = blurred.extra["uncertainty_terms"]["segmentation"]["area_mm2"]
    model = blurred.extra["uncertainty_terms"]["model"]["area_mm2"]
    assert 2 * math.hypot(model, s_sharp) <= tol < 2 * math.hypot(model, s_blur) and 2 * model <= tol
    assert sharp.quality.by_measure["area_mm2"].status == "ok"
    q = blurred.quality.by_measure["area_mm2"]
    assert q.status == "low_confidence" and q.reasons[0].startswith("area_mm2: the segmentation mask's edge")
    assert blurred.uncertainty["area_mm2"] > given.uncertainty["area_mm2"]


def test_each_number_takes_its_own_scale_from_the_model():
    """The model description's ``edge_sigma_scale`` scales each number's edge term on its own; a number it leaves
    out, and a model without one, get EDGE_RAMP_SCALE; a bad one is named at load."""
    vals = {"area_mm2": math.pi * 100.0, "perimeter_mm": 2 * math.pi * 10.0, "mean_depth_mm": 2.0}
    edge = {"band_px": 3.0, "radius_px": 40.0}
    plain = su.outline_sigma(vals, edge)
    scales = su.edge_scales({"area_mm2": 0.75, "length_mm": 3.0})
    scaled = su.outline_sigma(vals, {**edge, "scale": scales})
    for k in su.OUTLINE_KEYS:
        want = {"area_mm2": 0.75, "length_mm": 3.0}.get(k, su.EDGE_RAMP_SCALE) / su.EDGE_RAMP_SCALE
        assert scaled[k] == pytest.approx(want * plain[k], rel=1e-12), k
    assert su.edge_scales(None) is None
    assert su.edge_scales(2.0) == {k: 2.0 for k in su.OUTLINE_KEYS}
    m, p = _disk(R=40.0, s=2.0)
    assert su.edge_statistics(m, p, threshold=0.5, scale=scales)["scale"] == scales
    assert "scale" not in su.edge_statistics(m, p, threshold=0.5)
    for bad, words in (
        ({"area": 1.0}, "unknown key"),
        ({"area_mm2": -1}, "positive"),
        ({"area_mm2": "x"}, "positive"),
        ([1.0], "must be a number or an object"),
        (True, "must be a number or an object"),
        ({"area_mm2": 10**400}, "positive"),
        (0, "must be a positive number, got 0"),
    ):
        with pytest.raises(ValueError, match=words):
            su.edge_scales(bad, "m.onnx.json")


def test_a_bad_edge_sigma_scale_is_refused_when_the_model_loads(tmp_path):
    import json

    from woundview.errors import SegmentationError
    from woundview.segmentation import ModelSpec, default_model_path

    d = json.loads(default_model_path().with_name(default_model_path().name + ".json").read_text())
    assert set(su.edge_scales(d["edge_sigma_scale"])) == set(su.OUTLINE_KEYS)  # the shipped model is calibrated
    d["edge_sigma_scale"] = {"area_mm2": 0}
    with pytest.raises(SegmentationError, match=r"x\.json: 'edge_sigma_scale' area_mm2 must be a positive number"):
        ModelSpec.from_dict(d, "x.json")
