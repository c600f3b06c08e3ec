"""The family bench's scoring: counts of ok-but-outside, within-but-not-ok and 2σ coverage on hand-made results."""

from __future__ import annotations

import pytest

from woundview.bench.family import KEYS, score_member, summarise

GT = {
    "area_mm2": 1000.0,
    "perimeter_mm": 120.0,
    "length_mm": 40.0,
    "width_mm": 30.0,
    "max_depth_mm": 5.0,
    "volume_mm3": 2000.0,
    "box_length_mm": 41.0,
    "box_width_mm": 31.0,
    "box_depth_mm": 5.5,
}


def _result(offsets: dict, statuses: dict, sigma: float = 1.0, limit_mm: float = 1.0) -> dict:
    vals = {k: GT[k] + offsets.get(k, 0.0) for k in KEYS}
    return {
        **vals,
        "uncertainty": {k: sigma for k in KEYS},
        "depth_detection": {"limit_mm": limit_mm},
        "quality": {
            "status": "ok" if all(v == "ok" for v in statuses.values()) else "low_confidence",
            "reasons": [],
            "by_measure": {k: {"status": statuses.get(k, "ok")} for k in KEYS},
        },
    }


def test_counts_follow_the_definitions():
    # area tolerance max(2 % of 1000, 0.25 × 120) = 30 mm²: +40 is outside, +10 within
    a = score_member("a", GT, _result({"area_mm2": 40.0}, {}))  # ok, outside
    b = score_member("b", GT, _result({"area_mm2": 10.0}, {"area_mm2": "low_confidence"}))  # within, not ok
    c = score_member("c", GT, _result({"area_mm2": -10.0}, {}))  # ok, within
    s = summarise([a, b, c])["keys"]["area_mm2"]
    assert s["n"] == 3
    assert s["ok_outside_count"] == 1 and s["ok_outside"] == pytest.approx(1 / 3)
    assert s["within"] == pytest.approx(2 / 3) and s["within_not_ok"] == pytest.approx(1 / 3)
    assert s["ok_of_within"] == pytest.approx(1 / 2)
    # σ = 1 mm²: none of ±10, +40 lies within 2σ
    assert s["coverage_2sigma"] == 0.0
    assert s["median_abs_error"] == pytest.approx(1.0)  # relative, in per cent
    # max depth within 0.5 mm: +0.3 within and covered by 2σ = 2 mm
    d = summarise([score_member("d", GT, _result({"max_depth_mm": 0.3}, {}))])["keys"]["max_depth_mm"]
    assert d["within"] == 1.0 and d["ok_outside_count"] == 0 and d["coverage_2sigma"] == 1.0


def test_depth_is_not_judged_below_the_detection_limit_and_a_failed_run_counts_against():
    shallow = dict(GT, max_depth_mm=0.8)
    s = score_member("s", shallow, _result({"max_depth_mm": 3.0}, {}, limit_mm=1.0))
    assert not s.numbers["max_depth_mm"]["judged"] and not s.numbers["volume_mm3"]["judged"]
    assert summarise([s])["keys"]["max_depth_mm"]["n"] == 0
    f = score_member("f", GT, None, note="exit 1")
    assert f.status == "failed"
    row = summarise([f])["keys"]["area_mm2"]
    assert row["within"] == 0.0 and row["ok"] == 0.0 and row["ok_outside_count"] == 0
