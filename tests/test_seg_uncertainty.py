"""The segmentation model's edge band → the outline numbers' 1σ (woundview.seg_uncertainty)."""

import math

import numpy as np
import pytest

from woundview import seg_uncertainty as su


def _disk(R=40.0, s=2.0, size=160):
    y, x = np.mgrid[:size, :size]
    r = np.hypot(x - size / 2 + 0.5, y - size / 2 + 0.5)
    p = 1.0 / (1.0 + np.exp(-(R - r) / s))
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
    # a circle of radius 10 mm whose edge band is 10 % of its radius: δ = (scale·0.1 + floor)·10 mm
    R = 10.0
    vals = {"area_mm2": math.pi * R ** 2, "perimeter_mm": 2 * math.pi * R, "mean_depth_mm": 2.0}
    s = su.outline_sigma(vals, {"relative_band": 0.1})
    d = (su.EDGE_SIGMA_SCALE * 0.1 + su.EDGE_SIGMA_FLOOR) * R
    # area of a circle grown by δ: d(πR²) = 2πR·δ; perimeter 2π·δ; diameters 2δ; volume P·δ·mean depth
    assert s["area_mm2"] == pytest.approx(2 * math.pi * R * d)
    assert s["perimeter_mm"] == pytest.approx(2 * math.pi * d)
    assert s["length_mm"] == pytest.approx(2 * d) and s["box_width_mm"] == pytest.approx(2 * d)
    assert s["volume_mm3"] == pytest.approx(2 * math.pi * R * d * 2.0)
    assert "max_depth_mm" not in s  # the deepest point lies inside the bed


def test_median_edge_picks_the_median_keyframe():
    st = {1: {"relative_band": 0.3}, 2: None, 3: {"relative_band": 0.1}, 4: {"relative_band": 0.2}}
    assert su.median_edge(st)["relative_band"] == 0.2
    assert su.median_edge({1: None}) is None
