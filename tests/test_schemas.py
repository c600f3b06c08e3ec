"""The result documents' one model and their published JSON Schemas (woundview/schemas/*.schema.json).

Every JSON file the commands write is validated against its schema — from real runs of ``measure`` (an ok and a
rejected result), ``reconstruct`` and ``segment --json`` on the session's pis4 phantom, and the phantom's own
ground truth — and read back through its model unchanged; the JSON examples in the docs validate too; bad
documents are refused with the file, the field and the problem named; the schemas and the models say the same.
"""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from woundview import schemas
from woundview.errors import CaptureError, InputError
from woundview.results import RECONSTRUCTION_SCHEMA, ReconstructionRecord, SegmentationSummary
from woundview.types import (
    MEASUREMENT_KEYS,
    MEASUREMENTS_CORE_KEYS,
    MEASUREMENTS_REQUIRED_KEYS,
    MEASUREMENTS_SCHEMA,
    QUALITY_STATUSES,
    Measurements,
)

jsonschema = pytest.importorskip("jsonschema")
from jsonschema import Draft202012Validator  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MODELS = {"measurements": Measurements, "reconstruction": ReconstructionRecord, "segmentation": SegmentationSummary}


def _validate(name: str, doc) -> None:
    errors = sorted(Draft202012Validator(schemas.load(name)).iter_errors(doc), key=lambda e: list(e.path))
    assert not errors, "\n".join(f"{'/'.join(map(str, e.path))}: {e.message[:200]}" for e in errors[:10])


def _invoke(args: list[str], code: int = 0):
    from woundview.cli import main

    r = CliRunner().invoke(main, args)
    assert r.exit_code == code, r.output
    return r


# -- what the commands write, once per session -----------------------------------------------------------
@pytest.fixture(scope="module")
def outputs(phantom_pis4, tmp_path_factory) -> dict[str, Path]:
    """Real runs on the session's pis4 phantom (ground-truth masks: no model in the measurement)."""
    from woundview.io import read_mask, write_mask

    tmp = tmp_path_factory.mktemp("schemas")
    gt_masks = phantom_pis4 / "gt" / "masks"
    out = {"ok": tmp / "ok", "rejected": tmp / "rejected", "recon": tmp / "recon", "seg": tmp / "seg"}
    _invoke(["measure", str(phantom_pis4), "--out", str(out["ok"]), "--masks", str(gt_masks)])
    empty = tmp / "empty-masks"  # no wound in any mask: rejected, and measurements.json says so
    for p in sorted(gt_masks.glob("*.png")):
        write_mask(empty / p.name, np.zeros_like(read_mask(p)))
    r = _invoke(["measure", str(phantom_pis4), "--out", str(out["rejected"]), "--masks", str(empty)], code=1)
    assert "rejected" in r.stderr
    r = _invoke(
        [
            "reconstruct",
            str(phantom_pis4),
            "--out",
            str(out["recon"]),
            "--frame-ids",
            "0,20,39",
            "--masks",
            str(gt_masks),
        ]
        + ["--json"]
    )
    out["recon_stdout"] = json.loads(r.stdout)
    r = _invoke(["segment", str(phantom_pis4 / "color" / "000000.png"), "--out", str(out["seg"]), "--json"])
    out["seg_stdout"] = json.loads(r.stdout)
    out["gt"] = phantom_pis4 / "gt"
    return out


def _doc(path: Path) -> dict:
    return json.loads(path.read_text())


def test_the_schemas_ship_in_the_package_and_are_draft_2020_12():
    from importlib import resources

    for name, file in schemas.NAMES.items():
        assert resources.files("woundview").joinpath("schemas", file).is_file()  # a package file: in the wheel
        s = schemas.load(name)
        assert s["$schema"] == "https://json-schema.org/draft/2020-12/schema"
        Draft202012Validator.check_schema(s)
    with pytest.raises(KeyError, match="no published schema 'boundary'"):
        schemas.load("boundary")


def test_measure_writes_measurements_json_of_the_schema_and_the_model(outputs):
    for case, status in (("ok", {"ok", "low_confidence"}), ("rejected", {"rejected"})):
        d = _doc(outputs[case] / "measurements.json")
        assert d["quality"]["status"] in status
        _validate("measurements", d)
        m = Measurements.from_dict(d, str(outputs[case] / "measurements.json"))
        back = m.to_dict()
        assert back == d and list(back) == list(d)  # same keys, same order, same values
        assert list(d)[: len(MEASUREMENTS_CORE_KEYS)] == list(MEASUREMENTS_CORE_KEYS)
        if case == "rejected":
            assert all(d[k] is None for k in MEASUREMENT_KEYS) and m.values() == dict.fromkeys(MEASUREMENT_KEYS)
        else:
            assert m.area_mm2 == d["area_mm2"] > 0 and m.quality.status_of("area_mm2") in status


def test_reconstruction_json_of_reconstruct_and_measure(outputs):
    for path in (outputs["recon"] / "reconstruction.json", outputs["ok"] / "reconstruction.json"):
        d = _doc(path)
        _validate("reconstruction", d)
        r = ReconstructionRecord.from_dict(d, str(path))
        assert r.to_dict() == d and list(r.to_dict()) == list(d) == list(ReconstructionRecord.keys())
    assert outputs["recon_stdout"] == _doc(outputs["recon"] / "reconstruction.json")  # --json prints the file
    assert ReconstructionRecord.from_dict(outputs["recon_stdout"]).kept_frames[0] == 0  # the first frame named


def test_segment_json_summary(outputs):
    d = outputs["seg_stdout"]
    _validate("segmentation", d)
    s = SegmentationSummary.from_dict(d)
    assert s.to_dict() == d and [im.name for im in s.images] == ["000000"]
    assert (outputs["seg"] / "000000.png").is_file() and not list(outputs["seg"].glob("*.json"))  # no sidecar file


def test_the_phantoms_ground_truth_is_a_measurements_document(outputs):
    d = _doc(outputs["gt"] / "measurements.json")
    _validate("measurements", d)
    Measurements.from_dict(d)


def test_the_records_example_folder_is_a_measurements_document(tmp_path):
    from woundview.records.example import example_measurements

    for q in QUALITY_STATUSES:
        d = example_measurements(10, 3, quality=q, reasons=[] if q == "ok" else ["why"])
        _validate("measurements", d)
        Measurements.from_dict(d)


# -- the docs' examples -------------------------------------------------------------------------------------
def _doc_examples() -> list[tuple[str, dict]]:
    out = []
    for md in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for i, block in enumerate(re.findall(r"```(?:json)?\n(.*?)```", md.read_text(), re.S)):
            try:
                doc = json.loads(block)
            except json.JSONDecodeError:
                continue
            if isinstance(doc, dict) and doc.get("schema") in (MEASUREMENTS_SCHEMA, RECONSTRUCTION_SCHEMA):
                out.append((f"{md.name} block {i}", doc))
    return out


def test_every_json_example_in_the_docs_validates():
    examples = _doc_examples()
    assert examples, "docs/measurements.md shows a measurements.json example"
    for where, doc in examples:
        name = "measurements" if doc["schema"] == MEASUREMENTS_SCHEMA else "reconstruction"
        _validate(name, doc)
        MODELS[name].from_dict(doc, where)


# -- the schemas and the models say the same ------------------------------------------------------------------
def test_schemas_and_models_agree():
    m = schemas.load("measurements")
    assert m["properties"]["schema"]["const"] == MEASUREMENTS_SCHEMA
    assert m["required"] == list(MEASUREMENTS_REQUIRED_KEYS)
    assert [k for k in m["properties"] if k in MEASUREMENT_KEYS] == list(MEASUREMENT_KEYS)
    assert all("unit " in m["properties"][k]["description"] for k in (*MEASUREMENT_KEYS, "area_sdc_mm2"))
    q = m["properties"]["quality"]["properties"]
    assert q["status"]["enum"] == list(QUALITY_STATUSES)
    assert list(q["by_measure"]["properties"]) == list(MEASUREMENT_KEYS)
    assert list(m["properties"]["uncertainty"]["properties"]) == list(MEASUREMENT_KEYS)
    r = schemas.load("reconstruction")
    assert r["properties"]["schema"]["const"] == RECONSTRUCTION_SCHEMA
    assert r["required"] == list(ReconstructionRecord.keys())
    s = schemas.load("segmentation")
    img = s["properties"]["images"]["items"]
    from dataclasses import fields

    from woundview.results import SegmentedImage

    assert s["required"] == [f.name for f in fields(SegmentationSummary)]
    assert img["required"] == [f.name for f in fields(SegmentedImage)]


# -- bad documents --------------------------------------------------------------------------------------------
def _bad_measurements(d: dict) -> list[tuple[str, dict, str]]:
    cases = []

    def case(label, change, match):
        doc = copy.deepcopy(d)
        change(doc)
        cases.append((label, doc, match))

    case("missing key", lambda x: x.pop("area_mm2"), r"missing area_mm2")
    case("missing quality", lambda x: x.pop("quality"), r"missing quality")
    case("wrong type", lambda x: x.update(area_mm2="12.5"), r"area_mm2 is '12.5', expected a finite number or null")
    case("a bool", lambda x: x.update(volume_mm3=True), r"volume_mm3 is True")
    case("wrong schema", lambda x: x.update(schema="woundview/measurements/2"), r"schema is 'woundview/measurements/2'")
    case("no schema", lambda x: x.pop("schema"), r"schema is None, expected 'woundview/measurements/1'")
    case("unknown status", lambda x: x["quality"].update(status="good"), r"quality.status must be ok, .*'good'")
    case("reasons not a list", lambda x: x["quality"].update(reasons="why"), r"quality.reasons must be a list")
    case(
        "unknown by_measure key",
        lambda x: x["quality"]["by_measure"].update(area={"status": "ok", "reasons": []}),
        r"quality by_measure: 'area' not a measurement",
    )
    case("uncertainty not an object", lambda x: x.update(uncertainty=[1, 2]), r"uncertainty is list")
    case("uncertainty value", lambda x: x["uncertainty"].update(area_mm2="1"), r"uncertainty.area_mm2 is '1'")
    return cases


def test_bad_measurements_are_refused_naming_file_field_and_problem(outputs, tmp_path):
    from woundview.records.measure_folder import read_measure_folder

    good = _doc(outputs["ok"] / "measurements.json")
    v = Draft202012Validator(schemas.load("measurements"))
    for label, doc, match in _bad_measurements(good):
        with pytest.raises(InputError, match=r"^/some/where/measurements\.json: " + match):
            Measurements.from_dict(doc, "/some/where/measurements.json")
        assert not v.is_valid(doc), label  # the published schema refuses it too
    assert not v.is_valid({**good, "area_mm2": 3.0, "quality": {"status": "rejected", "reasons": ["x"]}})
    with pytest.raises(InputError, match=r"measurements\.json: expected a JSON object"):
        Measurements.from_dict([good])
    # a measure folder says which file and which field, as a CaptureError
    folder = tmp_path / "m"
    folder.mkdir()
    (folder / "measurements.json").write_text(json.dumps({**good, "width_mm": "wide"}))
    with pytest.raises(CaptureError, match=r"m/measurements\.json: width_mm is 'wide'"):
        read_measure_folder(folder)


def test_bad_reconstruction_and_segmentation_documents(outputs):
    good = _doc(outputs["recon"] / "reconstruction.json")
    v = Draft202012Validator(schemas.load("reconstruction"))
    bad = [
        ({k: x for k, x in good.items() if k != "mesh"}, r"missing mesh"),
        ({**good, "schema": "woundview/reconstruction/0"}, r"schema is 'woundview/reconstruction/0'"),
        ({**good, "reference_frame": "0"}, r"reference_frame is str '0', expected an integer"),
        ({**good, "fit_residual_m": "small"}, r"fit_residual_m is str 'small'"),
        (
            {**good, "keyframes": [{**good["keyframes"][0], "T_reference_keyframe": [[1, 0], [0, 1]]}]},
            r"keyframes\[0\]\.T_reference_keyframe: expected a 4×4",
        ),
        ({**good, "keyframes": [{**good["keyframes"][0], "kept": 1}]}, r"keyframes\[0\]\.kept is int 1"),
    ]
    for doc, match in bad:
        with pytest.raises(InputError, match=r"^rec/reconstruction\.json: " + match):
            ReconstructionRecord.from_dict(doc, "rec/reconstruction.json")
        assert not v.is_valid(doc), match
    seg = outputs["seg_stdout"]
    img = seg["images"][0]
    for doc, match in [
        ({k: x for k, x in seg.items() if k != "licence"}, r"missing licence"),
        ({**seg, "images": [{**img, "wound_px": 1.5}]}, r"images\[0\]\.wound_px is float 1\.5"),
        ({**seg, "images": [{**img, "crop": [1, 2]}]}, r"images\[0\]\.crop: expected \[x0, y0, x1, y1\]"),
    ]:
        with pytest.raises(InputError, match=match):
            SegmentationSummary.from_dict(doc)
        assert not Draft202012Validator(schemas.load("segmentation")).is_valid(doc), match
