"""Exports: FHIR R4 (validated with fhir.resources R4B), CSV, JSON, PLY, GLB, the report; de-identification."""

from __future__ import annotations

import base64
import csv
import json
import re
import shutil
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from woundview.cli import main
from woundview.export import ExportError, export_from_store, export_source, write_export
from woundview.export.meshes import OPENCV_TO_GLTF, read_glb_json
from woundview.export.tables import read_json_export
from woundview.records import Actor, open_store
from woundview.records.example import write_example_measure_folder
from woundview.types import Mesh

PLANTED = {
    "name": "Zebediah Plantedname",
    "external_ref": "MRN-PLANT-4711",
    "serial": "SN-PLANT-0042",
    "pseudonym": "P-PLANTED77",
    "date": "2024-03-17",
    "operator": "nurse-planted",
    "meta": "PLANTED-META-7731",
    "note": "itches-planted",
}


def _png_with_text(png: bytes, key: str, value: str) -> bytes:
    """Insert a tEXt chunk (image metadata) right after IHDR."""
    data = key.encode() + b"\0" + value.encode()
    chunk = struct.pack(">I", len(data)) + b"tEXt" + data + struct.pack(">I", zlib.crc32(b"tEXt" + data))
    ihdr_end = 8 + 4 + 4 + 13 + 4
    return png[:ihdr_end] + chunk + png[ihdr_end:]


def _clinical_differs_from_box(folder: Path) -> None:
    doc = json.loads((folder / "measurements.json").read_text())
    doc.update(
        length_mm=18.2,
        width_mm=15.1,
        max_depth_mm=3.3,
        box_length_mm=25.0,
        box_width_mm=21.0,
        box_depth_mm=6.5,
        area_mm2=231.0,
        perimeter_mm=57.0,
        volume_mm3=420.0,
    )
    doc["uncertainty"].update(length_mm=0.4, width_mm=0.3, max_depth_mm=0.2, area_mm2=4.0)
    doc["area_sdc_mm2"] = 11.0
    doc["device"] = {"name": "Intel RealSense D435", "serial": PLANTED["serial"]}
    doc["source_path"] = f"/clinic/{PLANTED['name']}/{PLANTED['date']}/capture"
    (folder / "measurements.json").write_text(json.dumps(doc))


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    big = write_example_measure_folder(root / "big", radius_mm=10, depth_mm=3)
    _clinical_differs_from_box(big)
    img = big / "image.png"
    img.write_bytes(_png_with_text(img.read_bytes(), "Author", PLANTED["meta"]))
    low = write_example_measure_folder(
        root / "low", radius_mm=9, quality="low_confidence", reasons=["=cmd|' /C calc'!A0 wound touches the border"]
    )
    small = write_example_measure_folder(root / "small", radius_mm=6, depth_mm=2)
    rejected = write_example_measure_folder(root / "rejected", quality="rejected", reasons=["no wound found"])
    data = root / "data"
    actor = Actor(PLANTED["operator"], "operator", "pytest")
    with open_store(data, actor=actor) as s:
        pid = s.create_patient(
            pseudonym=PLANTED["pseudonym"],
            name=PLANTED["name"],
            external_ref=PLANTED["external_ref"],
            birth_date="1941-05-06",
        )
        wid = s.add_wound(pid, '=HYPERLINK("http://evil.example","left heel")', clock_reference="heel")
        dev = {"name": "Intel RealSense D435", "serial": PLANTED["serial"]}
        v1 = s.save_measurement(wid, big, visited_at=f"{PLANTED['date']}T09:00:00Z", device=dev)
        s.add_observation(
            v1.visit_id,
            undermining=[{"depth_mm": 15, "from_clock": 12, "to_clock": 3}],
            tissue={"granulation": 70, "slough": 30},
            exudate_amount="moderate",
            note=f"{PLANTED['name']} says it {PLANTED['note']}",
        )
        v2 = s.save_measurement(wid, low, visited_at="2024-03-31T09:00:00Z", device=dev)
        v3 = s.save_measurement(wid, small, visited_at="2024-04-14T09:00:00Z", device=dev)
        s.correct_measurement(v3.measurement_id, reason="depth corrected", values={"mean_depth_mm": -0.5})
        v4 = s.save_measurement(wid, rejected, visited_at="2024-04-21T09:00:00Z", device=dev)
    session_folder = root / "session"
    shutil.copytree(big, session_folder / "measure")
    (session_folder / "session.json").write_text(
        json.dumps(
            {
                "schema": "woundview/session/1",
                "patient": {"pseudonym": PLANTED["pseudonym"], "name": PLANTED["name"]},
                "wound": {"body_site": "left heel"},
                "visited_at": f"{PLANTED['date']}T09:00:00Z",
                "device": {"name": "D435", "serial": PLANTED["serial"]},
                "measure_dir": "measure",
            }
        )
    )
    return {
        "root": root,
        "data": data,
        "wid": wid,
        "visits": [v1, v2, v3, v4],
        "big": big,
        "low": low,
        "rejected": rejected,
        "session_measure": session_folder / "measure",
    }


def _export(world, source, fmt, name, deidentify=False):
    out = world["root"] / "out" / name
    if str(source).startswith(("wound:", "visit:")):
        with open_store(world["data"]) as s:
            return export_from_store(s, source, fmt, out, deidentify=deidentify)
    return write_export(export_source(source), fmt, out, deidentify=deidentify)


def _validate_r4(path: Path):
    bundle_mod = pytest.importorskip(
        "fhir.resources.R4B.bundle", reason="fhir.resources is not installed (pip install 'fhir.resources>=8')"
    )
    Bundle = bundle_mod.Bundle

    return Bundle.model_validate(json.loads(path.read_text()))


def _obs(bundle_json: dict) -> list[dict]:
    return [e["resource"] for e in bundle_json["entry"] if e["resource"]["resourceType"] == "Observation"]


# -- FHIR ----------------------------------------------------------------------------------------------
def test_fhir_wound_size_panel_from_clinical_numbers(world):
    out = _export(world, world["big"], "fhir", "big.fhir.json")
    _validate_r4(out)
    (obs,) = _obs(json.loads(out.read_text()))
    assert obs["code"]["coding"][0] == {"system": "http://loinc.org", "code": "72287-6", "display": "Wound size panel"}
    assert obs["status"] == "final" and obs["category"][0]["coding"][0]["code"] == "exam"
    comp = {c["code"]["coding"][0]["code"]: c for c in obs["component"]}
    doc = json.loads((world["big"] / "measurements.json").read_text())
    for code, key, unit, f in (
        ("39126-8", "length_mm", "cm", 0.1),
        ("39125-0", "width_mm", "cm", 0.1),
        ("39127-6", "max_depth_mm", "cm", 0.1),
        ("89260-4", "area_mm2", "cm2", 0.01),
    ):
        q = comp[code]["valueQuantity"]
        assert q["value"] == pytest.approx(doc[key] * f) and q["unit"] == q["code"] == unit
        assert q["system"] == "http://unitsofmeasure.org"
        assert comp[code]["extension"][0]["valueQuantity"]["value"] == pytest.approx(doc["uncertainty"][key] * f)
    assert comp["39126-8"]["valueQuantity"]["value"] == pytest.approx(1.82)  # not the box's 2.5
    assert comp["perimeter"]["code"]["coding"][0]["system"].startswith("urn:woundview")
    assert comp["volume"]["valueQuantity"] == {
        "value": pytest.approx(0.42),
        "unit": "cm3",
        "system": "http://unitsofmeasure.org",
        "code": "cm3",
    }
    assert any("Uncertainty" in n["text"] for n in obs["note"])
    assert obs["method"]["text"].startswith("woundview 0.1.0") and obs["derivedFrom"] and obs["device"]


def test_fhir_from_store_subject_bodysite_time_and_quality(world):
    out = _export(world, f"wound:{world['wid']}", "fhir", "wound.fhir.json")
    _validate_r4(out)
    b = json.loads(out.read_text())
    obs = _obs(b)
    assert [o["status"] for o in obs] == ["final", "preliminary", "final"]  # the rejected visit is left out
    assert obs[0]["effectiveDateTime"] == f"{PLANTED['date']}T09:00:00+00:00"
    assert any("Low confidence" in n["text"] and "border" in n["text"] for n in obs[1]["note"])
    patients = [e for e in b["entry"] if e["resource"]["resourceType"] == "Patient"]
    assert len(patients) == 1 and all(o["subject"]["reference"] == patients[0]["fullUrl"] for o in obs)
    assert obs[0]["bodySite"]["text"].endswith('"left heel")')
    devices = {e["fullUrl"]: e["resource"] for e in b["entry"] if e["resource"]["resourceType"] == "Device"}
    assert devices[obs[0]["device"]["reference"]]["serialNumber"] == PLANTED["serial"]


def test_fhir_refuses_rejected(world):
    with pytest.raises(ExportError, match="rejected.*no wound found"):
        _export(world, world["rejected"], "fhir", "rej.fhir.json")
    with pytest.raises(ExportError, match="rejected"):
        _export(world, f"visit:{world['visits'][3].visit_id}", "fhir", "rej2.fhir.json")
    r = CliRunner().invoke(
        main, ["export", str(world["rejected"]), "--format", "fhir", "--out", str(world["root"] / "out" / "rej3.json")]
    )
    assert r.exit_code == 1 and "rejected" in r.output
    assert not (world["root"] / "out" / "rej3.json").exists()


# -- CSV -----------------------------------------------------------------------------------------------
def _read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh, quoting=csv.QUOTE_NONNUMERIC))


def test_csv_round_trip_and_injection(world):
    out = _export(world, f"wound:{world['wid']}", "csv", "wound.csv")
    rows = _read_csv(out)
    assert len(rows) == 4  # one per visit (latest version), rejected included
    assert [r["quality_status"] for r in rows] == ["ok", "low_confidence", "ok", "rejected"]
    for col in ("area_mm2", "length_mm", "sigma_area_mm2", "volume_mm3", "area_sdc_mm2"):
        assert col in rows[0]
    with open_store(world["data"]) as s:
        for r, v in zip(rows, world["visits"]):
            m = s.latest_measurement(v.visit_id)
            for k in ("area_mm2", "length_mm", "max_depth_mm", "volume_mm3", "mean_depth_mm"):
                if m[k] is None:
                    assert r[k] == ""
                else:
                    assert isinstance(r[k], float) and r[k] == pytest.approx(m[k], rel=1e-12)
    text = out.read_text()
    assert rows[2]["mean_depth_mm"] == -0.5 and ",-0.5," in text  # a negative number stays a number
    assert rows[0]["body_site"].startswith("'=HYPERLINK")
    assert rows[1]["quality_reasons"].startswith("'=cmd")
    for cell in re.findall(r'"([^"]*(?:""[^"]*)*)"', text):
        assert not cell.startswith(("=", "+", "-", "@")), cell


# -- JSON ----------------------------------------------------------------------------------------------
def test_json_round_trip_with_provenance(world):
    out = _export(world, f"wound:{world['wid']}", "json", "wound.json")
    doc = read_json_export(out)
    assert doc["schema"] == "woundview/export/1" and len(doc["records"]) == 4
    with open_store(world["data"]) as s:
        for rec, v in zip(doc["records"], world["visits"]):
            m = s.latest_measurement(v.visit_id)
            assert rec["measurements"] == m["document"]
            p = rec["provenance"]
            assert (p["measurement_id"], p["version"], p["capture_sha256"]) == (
                m["id"],
                m["version"],
                m["capture_sha256"],
            )
            assert p["algorithm_version"] == "0.1.0" and p["files"]
    assert doc["records"][2]["provenance"]["supersedes_id"] is not None
    assert doc["records"][2]["provenance"]["reason"] == "depth corrected"
    assert doc["history"]["points"][0]["area_mm2"] == doc["records"][0]["measurements"]["area_mm2"]
    with pytest.raises(ExportError):
        bad = world["root"] / "out" / "bad.json"
        bad.write_text('{"schema": "other"}')
        read_json_export(bad)


# -- meshes --------------------------------------------------------------------------------------------
def test_ply_as_stored(world):
    out = _export(world, world["big"], "ply", "big.ply")
    header = out.read_bytes().split(b"end_header")[0].decode()
    assert "OpenCV" in header and "metres" in header
    a, b = Mesh.load_ply(world["big"] / "mesh.ply"), Mesh.load_ply(out)
    assert np.array_equal(a.vertices_m, b.vertices_m) and np.array_equal(a.faces, b.faces)
    assert np.array_equal(a.vertex_colors, b.vertex_colors)


def test_glb_in_gltf_axes(world):
    import trimesh

    out = _export(world, f"visit:{world['visits'][0].visit_id}", "glb", "v1.glb")
    gj = read_glb_json(out.read_bytes())
    extras = gj["scenes"][0]["extras"]["woundview"]
    assert "+Y up" in extras["frame"] and extras["units"] == "metres"
    src = Mesh.load_ply(world["big"] / "mesh.ply")
    tm = trimesh.load(out, file_type="glb", force="mesh", process=False)
    want = src.vertices_m @ OPENCV_TO_GLTF.T
    assert np.allclose(np.asarray(tm.vertices), want, atol=1e-6)
    # a rotation, not a mirror: face normals rotate with the vertices (winding kept)
    n_src = src.to_trimesh().face_normals @ OPENCV_TO_GLTF.T
    assert np.allclose(tm.face_normals, n_src, atol=1e-5)
    # the skin faces the camera: in OpenCV its normal points to −Z (toward the camera), in glTF to +Z (the viewer)
    assert np.median(tm.face_normals[:, 2]) > 0.9 or np.median(tm.face_normals[:, 2]) < -0.9


def test_mesh_export_refuses_damaged_file(world, tmp_path):
    data = tmp_path / "d"
    shutil.copytree(world["data"], data)
    with open_store(data) as s:
        files = s.capture_files(s.latest_measurement(world["visits"][0].visit_id)["capture_id"])
        files["mesh"][0].write_bytes(files["mesh"][0].read_bytes()[:-10])
        with pytest.raises(ExportError, match="damaged"):
            export_from_store(s, f"visit:{world['visits'][0].visit_id}", "ply", tmp_path / "x.ply")


# -- report --------------------------------------------------------------------------------------------
def test_report_shows_measurements_quality_trend_and_images(world):
    out = _export(world, f"visit:{world['visits'][2].visit_id}", "report", "v3.html")
    html = out.read_text()
    assert "<svg" in html and "Healing trend" in html and "Quality: OK" in html
    assert html.count("data:image/png;base64,") == 2
    assert "1.20 ± 0.02 cm" in html  # the small wound's length 12 mm, σ 2 %
    assert "@page" in html and "A4" in html
    assert "met" in html or "below" in html
    low = _export(world, f"visit:{world['visits'][1].visit_id}", "report", "v2.html").read_text()
    assert "LOW CONFIDENCE" in low and "touches the border" in low
    rej = _export(world, world["rejected"], "report", "rej.html").read_text()
    assert "REJECTED" in rej and "no wound found" in rej


# -- de-identification ---------------------------------------------------------------------------------
def _png_chunks(png: bytes) -> list[bytes]:
    i, kinds = 8, []
    while i < len(png):
        (n,) = struct.unpack(">I", png[i : i + 4])
        kinds.append(png[i + 4 : i + 8])
        i += 12 + n
    return kinds


@pytest.mark.parametrize("fmt", ["fhir", "csv", "json", "report", "ply", "glb"])
@pytest.mark.parametrize("source", ["wound", "folder"])
def test_deidentified_exports_hold_no_planted_identifier(world, fmt, source):
    src = f"wound:{world['wid']}" if source == "wound" else world["session_measure"]
    out = _export(world, src, fmt, f"deid-{source}.{fmt}", deidentify=True)
    raw = out.read_bytes()
    texts = [raw]
    if fmt == "report":
        for b64 in re.findall(rb"data:image/png;base64,([A-Za-z0-9+/=]+)", raw):
            png = base64.b64decode(b64)
            assert set(_png_chunks(png)) <= {b"IHDR", b"IDAT", b"IEND", b"PLTE", b"sRGB", b"gAMA", b"pHYs"}
            texts.append(png)
    for t in texts:
        for key, value in PLANTED.items():
            assert value.encode() not in t, (fmt, key)
            if key == "date":
                assert b"03-17" not in t
    if fmt in ("fhir", "csv", "json"):
        assert b"2024" in raw  # the year stays
    if fmt == "fhir":
        _validate_r4(out)


def test_identified_export_keeps_identifiers_the_deidentified_one_drops(world):
    raw = _export(world, f"wound:{world['wid']}", "json", "ident.json").read_bytes()
    assert PLANTED["name"].encode() in raw and PLANTED["serial"].encode() in raw
    rep = _export(world, f"visit:{world['visits'][0].visit_id}", "report", "ident.html").read_bytes()
    b64 = re.findall(rb"data:image/png;base64,([A-Za-z0-9+/=]+)", rep)[0]
    assert PLANTED["meta"].encode() not in base64.b64decode(b64)  # image metadata never reaches a report


# -- the command ---------------------------------------------------------------------------------------
def test_cli_export_from_store_is_audited(world, tmp_path):
    out = tmp_path / "w.csv"
    r = CliRunner().invoke(
        main, ["export", f"wound:{world['wid']}", "--format", "csv", "--out", str(out), "--data", str(world["data"])]
    )
    assert r.exit_code == 0, r.output
    assert r.stdout.strip() == str(out) and len(_read_csv(out)) == 4
    with open_store(world["data"]) as s:
        e = s.audit_entries(action="export")[-1]
    assert (e["actor"], e["wound_id"], e["detail"]["format"]) == ("cli", world["wid"], "csv")
    r = CliRunner().invoke(
        main, ["export", "wound:999999", "--format", "csv", "--out", str(out), "--data", str(world["data"])]
    )
    assert r.exit_code == 1 and "wound 999999" in r.output
    r = CliRunner().invoke(main, ["export", str(world["big"]), "--format", "docx", "--out", str(out)])
    assert r.exit_code == 2  # an unknown format is bad usage (pdf is a format since issue 14)


def test_report_uses_the_captures_reference_frame_as_wound_photo(tmp_path, world):
    from woundview.io import write_color
    from woundview.records import import_sessions

    stamp = tmp_path / "sessions" / "PAT-9" / "W1" / "20240301-093000"
    write_example_measure_folder(stamp / "v1", radius_mm=7, image=False)  # no photo of its own
    doc = json.loads((stamp / "v1" / "measurements.json").read_text())
    doc["reference_frame"] = 1
    (stamp / "v1" / "measurements.json").write_text(json.dumps(doc))
    for i, colour in enumerate([(0, 0, 255), (0, 255, 0)]):  # frame 1 (green) is the reference
        write_color(stamp / "capture" / "color" / f"{i:06d}.png", np.full((30, 40, 3), colour, np.uint8))
    (stamp / "session.json").write_text(
        json.dumps(
            {
                "schema": "woundview/session/1",
                "patient_id": "PAT-9",
                "wound_id": "W1",
                "saved_at": "2024-03-01T09:30:00",
                "shown_version": 1,
                "versions": [{"version": 1, "label": "measured", "folder": "v1"}],
            }
        )
    )
    data = tmp_path / "data"
    with open_store(data) as s:
        (r,) = import_sessions(s, tmp_path / "sessions")
        assert r.status == "imported", r.message
        assert s.mesh_file(r.visit_id).name == "mesh.ply"
        html = export_from_store(s, f"visit:{r.visit_id}", "report", tmp_path / "r.html").read_text()
    assert "reference frame of the capture" in html
    import cv2

    b64 = re.findall(r"data:image/png;base64,([A-Za-z0-9+/=]+)", html)[0]
    img = cv2.imdecode(np.frombuffer(base64.b64decode(b64), np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (30, 40, 3) and tuple(img[0, 0]) == (0, 255, 0)  # BGR of green
