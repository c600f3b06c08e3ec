"""Exports show each number's own status: CSV ``<key>_status`` columns, a FHIR interpretation per component,
the report's status beside each number — for a superficial wound (depth not measurable, outline fine), a
document written before per-number statuses (every number the overall status) and a rejected one."""

from __future__ import annotations

import csv
import io
import json
import re

import pytest

from woundview.export.fhir import COMPONENTS, MEASURE_QUALITY_SYSTEM, bundle
from woundview.export.report import report_html
from woundview.export.source import ExportSource, from_measure_folder
from woundview.export.tables import csv_columns, csv_text, json_document
from woundview.measure import DEPTH_KEYS
from woundview.records.example import write_example_measure_folder
from woundview.types import MEASUREMENT_KEYS

DEPTH_REASON = "no measurable depth: the deepest point (0.9 mm) is below the detection limit (1.5 mm)"
SUPERFICIAL = {
    k: {"status": "low_confidence" if k in DEPTH_KEYS else "ok", "reasons": [DEPTH_REASON] if k in DEPTH_KEYS else []}
    for k in MEASUREMENT_KEYS
}


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    root = tmp_path_factory.mktemp("per_measure")
    kw = dict(radius_mm=8, depth_mm=1, n=21)
    return {
        "superficial": from_measure_folder(
            write_example_measure_folder(
                root / "sup", quality="low_confidence", reasons=[DEPTH_REASON], by_measure=SUPERFICIAL, **kw
            )
        ),
        "old_low": from_measure_folder(
            write_example_measure_folder(root / "old", quality="low_confidence", reasons=["keyframe 2 dropped"], **kw)
        ),
        "ok": from_measure_folder(write_example_measure_folder(root / "ok", **kw)),
        "rejected": from_measure_folder(
            write_example_measure_folder(root / "rej", quality="rejected", reasons=["no wound found"], **kw)
        ),
    }


def _expected(name: str) -> dict[str, str]:
    return {
        "superficial": {k: v["status"] for k, v in SUPERFICIAL.items()},
        "old_low": dict.fromkeys(MEASUREMENT_KEYS, "low_confidence"),
        "ok": dict.fromkeys(MEASUREMENT_KEYS, "ok"),
        "rejected": dict.fromkeys(MEASUREMENT_KEYS, "rejected"),
    }[name]


@pytest.mark.parametrize("deid", [False, True])
def test_csv_has_a_status_column_per_number_appended(sources, deid):
    cols = csv_columns(deid)
    n = len(MEASUREMENT_KEYS)
    i = cols.index(f"{MEASUREMENT_KEYS[0]}_status")
    assert cols[i : i + n] == [f"{k}_status" for k in MEASUREMENT_KEYS]
    assert len(set(cols)) == len(cols) and all(k in cols[:i] for k in MEASUREMENT_KEYS)  # older columns kept
    # appended after them (issue 15): which version a row is, so older columns keep their place again
    assert cols[i + n :] == ["current", *([] if deid else ["label"]), "reanalysis_of_version", "pipeline_fingerprint"]
    for name in ("superficial", "old_low", "ok", "rejected"):
        text = csv_text(sources[name], deidentify_=deid)
        (row,) = list(csv.DictReader(io.StringIO(text), quoting=csv.QUOTE_NONNUMERIC))
        assert {k: row[f"{k}_status"] for k in MEASUREMENT_KEYS} == _expected(name), name
        assert row["quality_status"] == sources[name].records[0].quality_status


def test_json_export_carries_by_measure_as_measured(sources):
    doc = json_document(sources["superficial"])
    assert doc["records"][0]["measurements"]["quality"]["by_measure"] == SUPERFICIAL
    deid = json_document(sources["superficial"], deidentify_=True)
    assert deid["records"][0]["measurements"]["quality"]["by_measure"] == SUPERFICIAL


def _validate_r4(b: dict) -> None:
    bundle_mod = pytest.importorskip(
        "fhir.resources.R4B.bundle", reason="fhir.resources is not installed (pip install 'fhir.resources>=8')"
    )
    bundle_mod.Bundle.model_validate(json.loads(json.dumps(b)))


@pytest.mark.parametrize("name", ["superficial", "old_low", "ok"])
def test_fhir_component_interpretation_per_number(sources, name):
    b = bundle(sources[name])
    _validate_r4(b)
    (obs,) = [e["resource"] for e in b["entry"] if e["resource"]["resourceType"] == "Observation"]
    want = _expected(name)
    assert obs["status"] == ("final" if name == "ok" else "preliminary")  # the overall verdict, as before
    by_code = {c["code"]["coding"][0]["code"]: c for c in obs["component"]}
    for key, _system, code, _display, _unit, _f in COMPONENTS:
        c = by_code[code]
        if want[key] == "ok":
            assert "interpretation" not in c, key
        else:
            (interp,) = c["interpretation"]
            assert interp["coding"] == [
                {"system": MEASURE_QUALITY_SYSTEM, "code": "low-confidence", "display": "Low confidence"}
            ]
            reason = DEPTH_REASON if name == "superficial" else "keyframe 2 dropped"
            assert interp["text"] == f"Low confidence: {reason}", key
        assert "valueQuantity" in c  # a low-confidence number is still given
    if name == "superficial":  # the LOINC depth is marked, the LOINC area is not
        assert "interpretation" in by_code["39127-6"] and "interpretation" not in by_code["89260-4"]


def _status_cells(html: str) -> dict[str, tuple[str, str]]:
    """Measurement table row label → (data-status, cell text)."""
    table = html.split("<h2>Measurements</h2>", 1)[1].split("</table>", 1)[0]
    return {
        m.group(1): (m.group(2), m.group(3))
        for m in re.finditer(
            r"<tr><td>([^<]+)</td><td class='n'>[^<]*</td><td class='st [a-z_]+' data-status='([a-z_]+)'>([^<]*)</td>",
            table,
        )
    }


def test_report_shows_each_numbers_status(sources):
    cells = _status_cells(report_html(sources["superficial"]))
    assert cells["Area (3D surface)"] == ("ok", "OK")
    assert cells["Length (head–toe)"] == ("ok", "OK") and cells["Perimeter"] == ("ok", "OK")
    for row in ("Depth (deepest)", "Volume", "Mean depth"):
        assert cells[row] == ("low_confidence", "Low confidence (1)"), row  # (1): the first listed reason
    assert cells["Box extents (reference method)"] == ("low_confidence", "L, W: OK; D: Low confidence (1)")
    assert cells["Smallest detectable area change"] == ("ok", "OK")
    old = _status_cells(report_html(sources["old_low"]))
    assert len(old) == 9 and all(v == ("low_confidence", "Low confidence (1)") for v in old.values())
    assert all(v == ("ok", "OK") for v in _status_cells(report_html(sources["ok"])).values())
    rej = _status_cells(report_html(sources["rejected"]))
    assert rej and all(v[0] == "rejected" for v in rej.values())


def test_two_reasons_are_numbered_as_listed(sources):
    rec = sources["superficial"].records[0]
    doc = json.loads(json.dumps(rec.measurements))
    doc["quality"]["reasons"].append("the head direction is nearly perpendicular to the skin")
    for k in ("length_mm", "width_mm"):
        doc["quality"]["by_measure"][k] = {"status": "low_confidence", "reasons": [doc["quality"]["reasons"][1]]}
    from dataclasses import replace

    cells = _status_cells(report_html(ExportSource([replace(rec, measurements=doc)])))
    assert cells["Width"] == ("low_confidence", "Low confidence (2)")
    assert cells["Depth (deepest)"] == ("low_confidence", "Low confidence (1)")
    assert cells["Area (3D surface)"] == ("ok", "OK")
