"""The healing trend: PAR from the first visit and the 4- and 8-week rules, with the smallest detectable change."""

from __future__ import annotations

import math
from datetime import datetime, timedelta

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from woundview.records.history import HistoryPoint, change_threshold_mm2, compute_history

T0 = datetime(2024, 1, 1, 9, 0)


def pt(day, area, sdc=None, u=None, status="ok", vid=None):
    return HistoryPoint(
        vid if vid is not None else day,
        T0 + timedelta(days=day),
        day,
        1,
        status,
        [],
        area,
        u,
        sdc,
        3.0,
        None,
        400.0,
        None,
    )


def test_par_and_rules_met():
    h = compute_history([pt(0, 1000, 20), pt(28, 400, 20), pt(56, 50, 20)])
    assert [p.par_pct for p in h.points] == pytest.approx([0, 60, 95])
    assert [r.status for r in h.rules] == ["met", "met"] and h.flags == []
    assert h.points[1].change == "reduced"


def test_flags_when_confidently_below_the_rule():
    h = compute_history([pt(0, 1000, 20), pt(27, 700, 20), pt(57, 300, 20)])
    assert [r.status for r in h.rules] == ["not_met", "not_met"]
    assert h.flags == ["par_50_at_4_weeks", "par_90_at_8_weeks"]
    assert "below the 50 %" in h.rules[0].message


def test_a_change_below_the_sdc_is_not_a_change():
    # 3 % smaller but the SDC is 50 mm² (5 %): no detectable change
    h = compute_history([pt(0, 1000, 50), pt(14, 970, 50)])
    assert h.points[1].change == "no detectable change"
    assert h.points[1].par_low_pct < 0 < h.points[1].par_high_pct
    h = compute_history([pt(0, 1000, 10), pt(14, 970, 10)])
    assert h.points[1].change == "reduced"
    h = compute_history([pt(0, 1000, 10), pt(14, 1100, 10)])
    assert h.points[1].change == "increased" and h.points[1].par_pct == pytest.approx(-10)


def test_rule_near_the_threshold_is_indeterminate_within_the_sdc():
    # PAR 48 % with an SDC of 40 mm² (4 % of A0): 50 % is within reach → indeterminate, not a flag
    h = compute_history([pt(0, 1000, 40), pt(28, 520, 40)])
    assert h.rules[0].status == "indeterminate" and h.flags == []
    # the same PAR measured precisely is a flag
    h = compute_history([pt(0, 1000, 5), pt(28, 520, 5)])
    assert h.rules[0].status == "not_met"


def test_window_and_unusable_points():
    h = compute_history([pt(0, 1000, 10), pt(40, 100, 10)])  # day 40 is outside 21–35 and 49–63
    assert [r.status for r in h.rules] == ["not_assessed", "not_assessed"]
    h = compute_history(
        [
            pt(0, None, status="rejected"),
            pt(3, 1000, 10),
            pt(31, 900, 10, status="rejected"),
            pt(30, 480, 10, status="low_confidence"),
        ]
    )
    assert h.baseline_visit_id == 3
    assert h.rules[0].visit_id == 30 and h.rules[0].status == "met"
    assert "low-confidence" in h.rules[0].message
    assert compute_history([]).rules[0].status == "not_assessed"


def test_threshold_formula():
    assert change_threshold_mm2(10, 10, None, None) == pytest.approx(10)
    assert change_threshold_mm2(30, 40, None, None) == pytest.approx(math.sqrt((900 + 1600) / 2))
    assert change_threshold_mm2(None, None, 3, 4) == pytest.approx(1.96 * 5)
    assert change_threshold_mm2(None, None, None, None) == 0.0


@settings(max_examples=60, deadline=None)
@given(a0=st.floats(10, 1e5), frac=st.floats(0, 1.5), sdc_frac=st.floats(0, 0.2), scale=st.floats(0.1, 10))
def test_par_is_scale_free_and_flags_agree_with_interval(a0, frac, sdc_frac, scale):
    pts = [pt(0, a0, sdc_frac * a0), pt(28, frac * a0, sdc_frac * a0)]
    h = compute_history(pts)
    scaled = compute_history(
        [pt(0, a0 * scale, sdc_frac * a0 * scale), pt(28, frac * a0 * scale, sdc_frac * a0 * scale)]
    )
    assert scaled.points[1].par_pct == pytest.approx(h.points[1].par_pct, abs=1e-6)
    assert (
        scaled.rules[0].status == h.rules[0].status
        or abs(h.points[1].par_high_pct - 50) < 1e-6
        or abs(h.points[1].par_low_pct - 50) < 1e-6
    )
    p = h.points[1]
    r = h.rules[0]
    assert (r.status == "not_met") == (p.par_high_pct < 50)
    assert p.par_low_pct <= p.par_pct <= p.par_high_pct
