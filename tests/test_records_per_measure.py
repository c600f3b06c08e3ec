"""Per-number statuses in the records: the store keeps ``quality.by_measure`` as measured, older documents
(without it) still load, and the healing trend judges a visit on its *area's* own status."""

from __future__ import annotations

import json
from datetime import datetime, timedelta

import pytest

from woundview.errors import CaptureError
from woundview.measure import DEPTH_KEYS
from woundview.records import Actor, open_store
from woundview.records.example import write_example_measure_folder
from woundview.records.history import HistoryPoint, compute_history
from woundview.records.measure_folder import read_measure_folder
from woundview.types import MEASUREMENT_KEYS, Quality

DEPTH_REASON = "no measurable depth: the deepest point (0.9 mm) is below the detection limit (1.5 mm)"
#: a superficial wound: its depths are not measurable, its outline is
SUPERFICIAL = {
    k: {"status": "low_confidence" if k in DEPTH_KEYS else "ok", "reasons": [DEPTH_REASON] if k in DEPTH_KEYS else []}
    for k in MEASUREMENT_KEYS
}


@pytest.fixture
def folders(tmp_path):
    return {
        "base": write_example_measure_folder(tmp_path / "base", radius_mm=12, depth_mm=3, image=False, n=21),
        "superficial": write_example_measure_folder(
            tmp_path / "sup",
            radius_mm=8,
            depth_mm=1,
            image=False,
            n=21,
            quality="low_confidence",
            reasons=[DEPTH_REASON],
            by_measure=SUPERFICIAL,
        ),
        "old_low": write_example_measure_folder(
            tmp_path / "old",
            radius_mm=8,
            depth_mm=1,
            image=False,
            n=21,
            quality="low_confidence",
            reasons=["keyframe 2 dropped"],
        ),
    }


def test_old_and_new_measure_folders_load(folders):
    new = read_measure_folder(folders["superficial"])
    q = Quality.from_dict(new.measurements["quality"])
    assert new.quality_status == "low_confidence"
    assert q.status_of("area_mm2") == "ok" and q.status_of("max_depth_mm") == "low_confidence"
    old = read_measure_folder(folders["old_low"])
    assert "by_measure" not in old.measurements["quality"]
    q = Quality.from_dict(old.measurements["quality"])
    assert all(q.status_of(k) == "low_confidence" for k in MEASUREMENT_KEYS)


@pytest.mark.parametrize(
    "damage",
    [
        {"area_mm2": {"status": "rejected", "reasons": []}},  # worse than the overall low_confidence
        {"area": {"status": "ok", "reasons": []}},  # not a measurement
        {"area_mm2": {"status": "good", "reasons": []}},
    ],
)
def test_damaged_by_measure_is_refused_naming_the_file(folders, damage):
    mj = folders["superficial"] / "measurements.json"
    doc = json.loads(mj.read_text())
    doc["quality"]["by_measure"] = damage
    mj.write_text(json.dumps(doc))
    with pytest.raises(CaptureError, match="measurements.json.*by_measure"):
        read_measure_folder(folders["superficial"])


def test_store_keeps_by_measure_and_the_trend_uses_the_areas_status(tmp_path, folders):
    with open_store(tmp_path / "data", actor=Actor("nurse", "operator", "pytest")) as s:
        wid = s.add_wound(s.create_patient(), "left heel")
        s.save_measurement(wid, folders["base"], visited_at="2024-01-01T10:00:00Z")
        v1 = s.save_measurement(wid, folders["superficial"], visited_at="2024-01-29T10:00:00Z")
        h = s.wound_history(wid)
        doc = s.latest_measurement(v1.visit_id)["document"]
        assert doc["quality"]["by_measure"] == SUPERFICIAL  # kept as measured
        p = h.points[1]
        assert p.quality_status == "low_confidence" and p.area_status == "ok" and p.area_quality == "ok"
        assert h.rules[0].visit_id == p.visit_id and "low-confidence" not in h.rules[0].message
        # the same visit measured by an older version (no by_measure): the overall status marks the area
        wid2 = s.add_wound(s.create_patient(), "sacrum")
        s.save_measurement(wid2, folders["base"], visited_at="2024-01-01T10:00:00Z")
        s.save_measurement(wid2, folders["old_low"], visited_at="2024-01-29T10:00:00Z")
        h2 = s.wound_history(wid2)
        assert h2.points[1].area_quality == "low_confidence" and "low-confidence area" in h2.rules[0].message
        # a correction of the overall quality without by_measure: every number takes the corrected status
        c = s.correct_measurement(
            s.latest_measurement(v1.visit_id)["id"],
            reason="depth checked by probe",
            quality={"status": "ok", "reasons": []},
        )
        q = Quality.from_dict(s.measurement(c.measurement_id)["document"]["quality"])
        assert all(q.status_of(k) == "ok" for k in MEASUREMENT_KEYS)
        # and one that gives by_measure keeps it
        c2 = s.correct_measurement(
            c.measurement_id,
            reason="depth not measurable after all",
            quality={"status": "low_confidence", "reasons": [DEPTH_REASON], "by_measure": SUPERFICIAL},
        )
        assert s.measurement(c2.measurement_id)["document"]["quality"]["by_measure"] == SUPERFICIAL


def test_history_marks_and_counts_on_the_area_status():
    t0 = datetime(2024, 1, 1, 9)

    def pt(day, area, status, area_status=None):
        return HistoryPoint(
            day,
            t0 + timedelta(days=day),
            day,
            1,
            status,
            [],
            area,
            5.0,
            20.0,
            3.0,
            0.2,
            500.0,
            20.0,
            area_status=area_status,
        )

    depth_only = compute_history([pt(0, 1000, "ok"), pt(28, 400, "low_confidence", "ok")])
    area_too = compute_history([pt(0, 1000, "ok"), pt(28, 400, "low_confidence", "low_confidence")])
    old = compute_history([pt(0, 1000, "ok"), pt(28, 400, "low_confidence")])
    assert [h.rules[0].status for h in (depth_only, area_too, old)] == ["met"] * 3
    assert "low-confidence" not in depth_only.rules[0].message
    assert "low-confidence area" in area_too.rules[0].message and "low-confidence area" in old.rules[0].message
    # a rejected visit never counts, whatever it says of its area
    rej = compute_history([pt(0, 1000, "ok"), pt(28, 400, "rejected", "rejected")])
    assert rej.rules[0].status == "not_assessed" and not rej.points[1].usable
