"""Per-number quality: each number of MEASUREMENT_KEYS carries its own status, the overall one is the worst.

The semantics of ``Quality.downgrade(status, reason, keys)`` are checked against a plain oracle (every
downgrade replayed by hand); the rules of :func:`measure_wound` against their own cases: a noisy flat disk
(the flat phantom's "no measurable depth") must leave its outline's numbers ``ok`` and only its depths
``low_confidence``; a file written before per-number statuses must load with the overall status on each.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from _measure_shapes import Shape, facing_pose, flat_ellipse, noisy
from hypothesis import given, settings
from hypothesis import strategies as st

from woundview.errors import InputError
from woundview.measure import DEPTH_KEYS, measure_wound
from woundview.pipeline.model_masks import EDGE_KEYS, _segmentation_quality
from woundview.types import MEASUREMENT_KEYS, Measurements, Quality

ORDER = ("ok", "low_confidence", "rejected")

downgrades = st.lists(
    st.tuples(
        st.sampled_from(ORDER),
        st.integers(0, 4),  # reason index (repeats are the same reason)
        st.one_of(st.none(), st.sets(st.sampled_from(MEASUREMENT_KEYS), min_size=1)),
    ),
    max_size=8,
)


@settings(max_examples=200, deadline=None)
@given(downgrades)
def test_downgrade_per_key_matches_a_replay(steps):
    q = Quality()
    for status, r, keys in steps:
        q.downgrade(status, f"reason {r}", None if keys is None else sorted(keys))
    # the oracle: replay each step on every number it names (a rejection names every number)
    want = {k: ("ok", []) for k in MEASUREMENT_KEYS}
    overall, overall_reasons = "ok", []
    for status, r, keys in steps:
        names = MEASUREMENT_KEYS if keys is None or status == "rejected" else keys
        for k in names:
            s, rs = want[k]
            want[k] = (max(s, status, key=ORDER.index), rs + ([f"reason {r}"] if f"reason {r}" not in rs else []))
        overall = max(overall, status, key=ORDER.index)
        if f"reason {r}" not in overall_reasons:
            overall_reasons.append(f"reason {r}")
    assert q.status == overall and q.reasons == overall_reasons
    for k in MEASUREMENT_KEYS:
        assert (q.status_of(k), q.reasons_of(k)) == want[k], k
    # the overall status is the worst number's (every step names at least one number)
    assert q.status == max((q.status_of(k) for k in MEASUREMENT_KEYS), key=ORDER.index)
    # and the JSON form reads back to the same verdicts
    back = Quality.from_dict(json.loads(json.dumps(q.to_dict())))
    assert back == q


def test_a_depth_only_downgrade_leaves_the_area_ok():
    q = Quality()
    q.downgrade("low_confidence", "no measurable depth", keys=DEPTH_KEYS)
    assert q.status == "low_confidence" and q.reasons == ["no measurable depth"]
    assert q.status_of("area_mm2") == "ok" and q.reasons_of("area_mm2") == []
    assert q.status_of("max_depth_mm") == "low_confidence"
    assert q.to_dict()["by_measure"]["volume_mm3"] == {"status": "low_confidence", "reasons": ["no measurable depth"]}
    q.downgrade("low_confidence", "wound cut by the image border")  # keys=None: every number
    assert q.reasons_of("area_mm2") == ["wound cut by the image border"]
    assert q.reasons_of("max_depth_mm") == ["no measurable depth", "wound cut by the image border"]
    q.downgrade("rejected", "no wound faces", keys=["area_mm2"])  # a rejection is never partial
    assert all(q.status_of(k) == "rejected" for k in MEASUREMENT_KEYS)


@pytest.mark.parametrize("keys", [[], ["area"], "area_mm2", ["area_mm2", "depth_mm"]])
def test_downgrade_refuses_what_is_not_a_list_of_numbers(keys):
    q = Quality()
    with pytest.raises(InputError):
        q.downgrade("low_confidence", "x", keys=keys)
    assert q == Quality()  # nothing changed
    with pytest.raises(InputError):
        q.status_of("area")


def test_older_files_without_by_measure_mean_the_overall_status_on_every_number():
    q = Quality.from_dict({"status": "low_confidence", "reasons": ["keyframe 3 dropped"]})
    assert all(
        q.status_of(k) == "low_confidence" and q.reasons_of(k) == ["keyframe 3 dropped"] for k in MEASUREMENT_KEYS
    )
    assert Quality.from_dict({"status": "ok", "reasons": []}) == Quality()
    # the constructor the UI and older code use means the same
    assert Quality("low_confidence", ["keyframe 3 dropped"]) == q
    # a partial by_measure: the numbers left out take the overall status
    p = Quality.from_dict(
        {"status": "low_confidence", "reasons": ["d"], "by_measure": {"area_mm2": {"status": "ok", "reasons": []}}}
    )
    assert p.status_of("area_mm2") == "ok" and p.status_of("length_mm") == "low_confidence"
    # a rejected file: every number rejected whatever its by_measure says
    r = Quality.from_dict(
        {"status": "rejected", "reasons": ["no wound"], "by_measure": {"area_mm2": {"status": "ok", "reasons": []}}}
    )
    assert all(r.status_of(k) == "rejected" for k in MEASUREMENT_KEYS)


@pytest.mark.parametrize(
    "bad",
    [
        {"status": "ok", "reasons": [], "by_measure": {"area_mm2": {"status": "low_confidence", "reasons": ["x"]}}},
        {"status": "ok", "reasons": [], "by_measure": {"depth_mm": {"status": "ok", "reasons": []}}},
        {"status": "ok", "reasons": [], "by_measure": {"area_mm2": {"status": "fine", "reasons": []}}},
        {"status": "ok", "reasons": [], "by_measure": {"area_mm2": {"status": "ok", "reasons": "none"}}},
        {"status": "ok", "reasons": [], "by_measure": ["area_mm2"]},
        {"status": "ok", "reasons": "none"},
    ],
)
def test_damaged_by_measure_is_an_input_error(bad):
    with pytest.raises(InputError):
        Quality.from_dict(bad)


def test_measurements_json_carries_by_measure_and_reads_back():
    q = Quality()
    q.downgrade("low_confidence", "the head direction is nearly perpendicular", keys=["length_mm", "width_mm"])
    m = Measurements(area_mm2=100.0, length_mm=12.0, width_mm=9.0, quality=q)
    d = json.loads(m.to_json())
    assert d["quality"]["status"] == "low_confidence"
    assert set(d["quality"]["by_measure"]) == set(MEASUREMENT_KEYS)
    assert {k for k, v in d["quality"]["by_measure"].items() if v["status"] != "ok"} == {"length_mm", "width_mm"}
    assert Quality.from_dict(d["quality"]) == q
    assert Quality(**d["quality"]) == q  # the keyword form (dicts for by_measure) is accepted too


def _noisy_flat(seed: int, sigma: float = 0.0002) -> Shape:
    return noisy(flat_ellipse(0.015, 0.015, spacing=0.0006, T=facing_pose(np.random.default_rng(seed))), sigma, seed)


@pytest.mark.parametrize("seed", [0, 1])
def test_flat_noisy_disk_area_ok_depth_low_confidence(seed):
    """The flat phantom's case: no measurable depth, but a sound outline (area within the noise)."""
    sh = _noisy_flat(seed)
    m = measure_wound(sh.mesh, sh.face_labels, head_direction=sh.head_camera, surface_sigma_m=0.0002).measurements
    q = m.quality
    assert m.extra["depth_detection"]["detected"] is False
    assert q.status == "low_confidence"  # the overall verdict is the worst number's
    assert set(m.extra["depth_detection"]["applies_to"]) == set(DEPTH_KEYS)
    for k in MEASUREMENT_KEYS:
        if k in DEPTH_KEYS:
            assert q.status_of(k) == "low_confidence", k
            assert any("no measurable depth" in r for r in q.reasons_of(k)), (k, q.reasons_of(k))
        else:
            assert q.status_of(k) == "ok", (k, q.reasons_of(k))
    # (the area's value is not checked here: independent per-vertex noise of 0.2 mm on a 0.6 mm grid
    # inflates a triangle sum by ≈ 18 %, which no reconstructed surface shows — the flat phantom's +1.2 %)


def test_earlier_stages_per_number_verdicts_pass_through_measure_wound_unchanged():
    sh = flat_ellipse(0.012, 0.012, spacing=0.0006, T=facing_pose(np.random.default_rng(5)))  # exact: all ok
    before = Quality()
    before.downgrade("low_confidence", "an earlier stage doubts the length", keys=["length_mm"])
    snapshot = before.copy()
    m = measure_wound(sh.mesh, sh.face_labels, head_direction=sh.head_camera, quality=before).measurements
    assert before == snapshot  # copied, not mutated
    assert m.quality.status_of("length_mm") == "low_confidence"
    assert [k for k in MEASUREMENT_KEYS if m.quality.status_of(k) != "ok"] == ["length_mm"], m.quality.to_dict()


def test_an_unsure_model_edge_lowers_every_number_but_the_deepest_point():
    masks = {i: np.ones((4, 4), bool) for i in range(3)}
    q = Quality()
    _segmentation_quality(q, {i: {"edge_band": 0.3} for i in range(3)}, masks, 0.1)
    assert q.status == "low_confidence"
    assert {k for k in MEASUREMENT_KEYS if q.status_of(k) == "low_confidence"} == set(EDGE_KEYS)
    assert q.status_of("max_depth_mm") == "ok"
    q2 = Quality()
    _segmentation_quality(q2, {i: {"edge_band": 0.05} for i in range(3)}, masks, 0.1)  # below the limit
    assert q2 == Quality()


def test_the_quality_rules_are_one_table_of_known_statuses():
    """measure_wound's rules are records evaluated in order by one loop (woundview.measure.quality)."""
    from woundview.measure import QUALITY_RULES
    from woundview.types import QUALITY_STATUSES

    names = [r.name for r in QUALITY_RULES]
    assert len(set(names)) == len(names) >= 12
    assert all(r.status in QUALITY_STATUSES and r.status != "ok" for r in QUALITY_RULES)
