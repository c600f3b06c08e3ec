"""The app on the records store, without a browser: sign-in, saving as a visit, audit, reopening, keyframes,
history text, the decimated browser mesh."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _ui_standins import (
    K,
    standin_controller,
    synthetic_frame,
)

from woundview.errors import InputError
from woundview.records.history import HistoryPoint, compute_history
from woundview.types import Mesh
from woundview.ui.browser_mesh import BROWSER_MAX_FACES, WOUND_TINT, browser_mesh
from woundview.ui.controller import AppController, KeyframeImage, ResultView, app_order
from woundview.ui.pipeline import bed_face_mask, saved_keyframes
from woundview.ui.presentation import history_markdown, version_text
from woundview.ui.records import AppRecords, write_keyframe_images


@pytest.fixture
def records(tmp_path):
    r = AppRecords.open(tmp_path / "data")
    yield r
    r.close()


def captured(tmp_path, records) -> AppController:
    c = standin_controller(tmp_path / "data", records)
    assert c.start_capture("tablet").ok
    for i in list(range(12)) + [0]:
        c.on_frame(synthetic_frame(i))
    assert c.stage == "result", c.message
    return c


def test_sign_in_creates_the_first_admin_then_checks_pins(records):
    assert not records.has_operators()
    assert records.sign_in("nurse1", "12", "10.0.0.5")[0] is None  # too short for the first account
    actor, msg = records.sign_in("nurse1", "2468", "10.0.0.5")
    assert actor is not None and actor.role == "admin" and actor.origin == "10.0.0.5" and "first account" in msg
    assert records.sign_in("nurse1", "0000", "10.0.0.6")[0] is None
    assert records.sign_in("nobody", "2468", "10.0.0.6")[0] is None
    records.add_operator("viewer1", "1357", "viewer", actor)
    v, _ = records.sign_in("viewer1", "1357", "10.0.0.7")
    assert v.role == "viewer"
    with pytest.raises(InputError, match="only an admin"):
        records.add_operator("x", "9999", "operator", v)  # only an admin adds accounts
    acts = [(a["action"], a["actor"], a["origin"]) for a in records.store.audit_entries()]
    assert ("login", "nurse1", "10.0.0.5") in acts and ("login_failed", "nurse1", "10.0.0.6") in acts


def test_save_into_the_store_and_reopen_with_keyframes(tmp_path, records):
    c = captured(tmp_path, records)
    assert not c.correct_at_pixel(0, int(K.cx), int(K.cy), "remove", confirm=True).ok  # signed in first
    actor, _ = records.sign_in("nurse1", "2468", "127.0.0.1")
    assert c.correct_at_pixel(0, int(K.cx), int(K.cy), "remove", actor, confirm=True).ok
    assert not c.save("P-001", "heel").ok  # signed in first
    c.select_version(1)  # the automatic one shown: the visit's current version
    r = c.save("P-001", "heel", actor=actor)
    assert r.ok, r.message
    assert "current: version 1 — automatic" in r.message
    versions = records.store.measurement_versions(c.saved_visit)
    # numbered, ordered and labelled as in the app; one capture for the sweep; the shown one is current
    assert [(v["version"], v["reason"]) for v in versions] == [(1, "automatic"), (2, "removed a region on image 1")]
    assert len({v["capture_id"] for v in versions}) == 1
    assert records.store.current_measurement(c.saved_visit)["version"] == 1
    files = records.store.measurement_files(versions[1]["id"])
    assert any(k.startswith("capture/") for k in files) and "keyframes/camera.json" in files
    kf_roles = sorted(k for k in files if k.startswith("keyframes/") and k.endswith(".jpg"))
    assert kf_roles == [f"keyframes/{kf.index:06d}.jpg" for kf in c.versions[1].view.keyframes]
    # each version's own measurements.json, the numbers the app showed for it
    for v, row in zip(c.versions, versions):
        doc = json.loads(records.store.measurement_files(row["id"])["measurements"][0].read_text())
        assert doc["area_mm2"] == pytest.approx(v.view.measurements.area_mm2)
    assert versions[0]["area_mm2"] > versions[1]["area_mm2"]
    saves = [a for a in records.store.audit_entries() if a["actor"] == "nurse1" and a["action"] != "login"]
    assert saves and {a["origin"] for a in saves} == {"127.0.0.1"}
    rows = c.saved_sessions()
    assert rows[0]["key"] == c.saved_visit and rows[0]["label"].startswith("P-001 / heel — ")
    areas = [v.view.measurements.area_mm2 for v in c.versions]

    c2 = captured(tmp_path, records)
    assert c2.reopen_saved(rows[0]["key"]).ok, c2.message
    assert [(v.number, v.label) for v in c2.versions] == [(1, "automatic"), (2, "removed a region on image 1")]
    assert [v.view.measurements.area_mm2 for v in c2.versions] == pytest.approx(areas)
    assert c2.result.label == "automatic" and c2.result.number == 1  # the visit's current, as saved
    assert c2.session_ids == ("P-001", "heel") and c2.wound_id == c.wound_id
    assert c2.select_version(2).ok and c2.result.label == "removed a region on image 1"
    # saving the reopened visit again with version 2 shown: no new visit, the current version changes (audited)
    n_visits = len(records.visits())
    r = c2.save("P-001", "heel", actor=actor)
    assert r.ok and "current: version 2" in r.message, r.message
    assert len(records.visits()) == n_visits and c2.saved_visit == c.saved_visit
    assert records.store.current_measurement(c.saved_visit)["version"] == 2
    (audit,) = [a for a in records.store.audit_entries(action="set_current_version")]
    assert (audit["actor"], audit["detail"]["version"], audit["detail"]["previous_version"]) == ("nurse1", 2, 1)
    assert records.history(c.wound_id).points[-1].area_mm2 == pytest.approx(areas[1])
    hist = records.history(c.wound_id)
    assert len([p for p in hist.points if p.usable]) == 1


def test_reopened_versions_keep_their_numbers_whichever_was_shown(tmp_path, records):
    actor, _ = records.sign_in("nurse1", "2468", "127.0.0.1")
    saved = {}
    for shown in (1, 2, 3):
        c = captured(tmp_path, records)
        assert c.correct_at_pixel(0, int(K.cx), int(K.cy), "remove", actor, confirm=True).ok
        assert c.correct_at_pixel(0, int(K.cx), int(K.cy), "add", actor, confirm=True).ok
        assert len(c.versions) == 3
        before = [(v.number, v.label, v.view.measurements.area_mm2) for v in c.versions]
        c.select_version(shown)
        assert c.save("P-002", "sacrum", actor=actor).ok, c.message
        saved[shown] = (c.saved_visit, before)
    for shown, (visit, before) in saved.items():
        rows = records.store.measurement_versions(visit)
        assert [(r["version"], r["reason"]) for r in rows] == [b[:2] for b in before]  # the app's numbers
        assert records.store.current_measurement(visit)["version"] == shown
    for shown, (visit, before) in saved.items():
        c2 = captured(tmp_path, records)
        assert c2.reopen_saved(visit).ok, c2.message
        assert [(v.number, v.label) for v in c2.versions] == [b[:2] for b in before]
        assert [v.view.measurements.area_mm2 for v in c2.versions] == pytest.approx([b[2] for b in before])
        assert c2.result.number == shown
        assert c2.versions[0].label == "automatic"
        assert c2.result.view.measurements.area_mm2 == pytest.approx(before[shown - 1][2])
        assert "**3 version(s)**; the automatic one (1) is kept." in version_text(c2)


def test_app_order_falls_back_to_the_stores_order():
    rows = [({"app_version": 2},), ({"app_version": 3},), ({"app_version": 1},)]
    assert app_order(rows) == [2, 0, 1]
    # a correction made in the store after the app's save has no app number: it follows the app's versions
    assert app_order([({"app_version": 2},), ({"app_version": 1},), ({},)]) == [1, 0, 2]
    assert app_order([({},), ({},)]) == [0, 1]  # an imported session folder: the store's order
    assert app_order([({"app_version": 1},), ({"app_version": 1},)]) == [0, 1]  # not distinct
    assert app_order([({"app_version": 3},), ({"app_version": 1},)]) == [0, 1]  # not 1..k


def test_keyframe_images_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    kfs = []
    for _i, idx in enumerate((0, 13, 26)):
        color = np.full((K.height, K.width, 3), (200, 150, 120), np.uint8)
        color[20:60, 30:90] = (120, 30, 30)
        mask = np.zeros((K.height, K.width), bool)
        mask[20:60, 30:90] = True
        T = np.eye(4)
        T[:3, 3] = rng.normal(size=3) * 0.01
        kfs.append(KeyframeImage(idx, color, None, mask, T))
    out = tmp_path / "v1"
    files = write_keyframe_images(kfs, K, out)
    from woundview.io import write_mask, write_poses

    for kf in kfs:
        write_mask(out / "masks" / f"{kf.index:06d}.png", kf.mask)
    write_poses(out / "poses.txt", [(kf.index, kf.T_reference_keyframe) for kf in kfs])
    assert set(files) == {"keyframes/camera.json"} | {f"keyframes/{kf.index:06d}.jpg" for kf in kfs}
    back = saved_keyframes(out)
    assert [k.index for k in back] == [0, 13, 26]
    for a, b in zip(kfs, back):
        assert np.array_equal(a.mask, b.mask)
        assert np.allclose(a.T_reference_keyframe, b.T_reference_keyframe, atol=1e-8)
        assert np.abs(a.color.astype(int) - b.color.astype(int)).mean() < 3  # JPEG quality 90


def grid_mesh(n: int) -> Mesh:
    """A flat n×n grid 0.3 m in front of the camera, 6 cm wide; 2·(n−1)² faces."""
    y, x = np.mgrid[0:n, 0:n] / (n - 1) * 0.06 - 0.03
    v = np.stack([x.ravel(), y.ravel(), np.full(n * n, 0.3)], 1)
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([b, d, c], 1)])
    return Mesh(v, faces, np.full((n * n, 3), 200, np.uint8))


def test_browser_mesh_is_decimated_and_keeps_the_tinted_bed():
    mesh = grid_mesh(181)  # 64,800 faces
    centre = mesh.vertices_m[mesh.faces].mean(axis=1)
    bed = np.hypot(centre[:, 0], centre[:, 1]) < 0.01
    rv = ResultView(None, mesh, bed, [], None, None, [], K)  # type: ignore[arg-type]
    verts, faces, colors = browser_mesh(rv)
    assert len(faces) <= BROWSER_MAX_FACES and len(faces) > 0.9 * BROWSER_MAX_FACES
    tint = np.array([200, 200, 200]) * 0.45 + WOUND_TINT * 0.55
    r = np.hypot(verts[:, 0], verts[:, 1])
    inside = np.abs(colors[r < 0.008].astype(float) - tint).max(axis=1)
    outside = np.abs(colors[r > 0.012].astype(float) - 200).max(axis=1)
    assert np.percentile(inside, 95) < 3  # the bed stays tinted (only vertices at its edge blend)
    assert np.percentile(outside, 95) < 3  # the skin stays as it was
    tri = verts[faces]  # every face still faces the camera at the origin
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert (np.einsum("ij,ij->i", n, tri.mean(axis=1)) <= 0).all()
    small = grid_mesh(21)
    rv2 = ResultView(None, small, None, [], None, None, [], K)  # type: ignore[arg-type]
    assert len(browser_mesh(rv2)[1]) == small.n_faces  # a small mesh goes as it is


def test_bed_faces_recovered_from_wound_bed_ply(tmp_path):
    mesh = grid_mesh(11)
    sel = np.zeros(mesh.n_faces, bool)
    sel[[3, 4, 5, 40, 41]] = True
    f = mesh.faces[sel]
    used, inv = np.unique(f, return_inverse=True)
    bed = Mesh(mesh.vertices_m[used], inv.reshape(-1, 3))
    mesh.save_ply(tmp_path / "mesh.ply")
    bed.save_ply(tmp_path / "bed.ply")
    got = bed_face_mask(Mesh.load_ply(tmp_path / "mesh.ply"), Mesh.load_ply(tmp_path / "bed.ply"))
    assert np.array_equal(got, sel)


def test_history_text_shows_par_and_a_failed_rule():
    import datetime as dt

    t0 = dt.datetime(2026, 1, 5, tzinfo=dt.timezone.utc)
    pts = [
        HistoryPoint(i + 1, t0 + dt.timedelta(days=d), i + 1, 1, "ok", [], a, 5.0, 20.0, 3.0, 0.2, 500.0, 20.0)
        for i, (d, a) in enumerate(((0, 1000.0), (14, 900.0), (28, 850.0)))
    ]
    hist = compute_history(pts, 1)
    text = history_markdown(hist, "P-1", "heel")
    assert "Area reduction since the first visit: **15 %** at day 28" in text
    assert "≥ 50 % reduction at 4 weeks: **NOT MET**" in text and "Not healing as expected" in text
    assert "≥ 90 % reduction at 8 weeks: **not assessed" in text


def test_a_reopened_version_draws_its_frustums_with_the_stored_camera(tmp_path):
    """keyframes/camera.json (written with the keyframe images) is what saved_view uses, not the default camera."""
    from woundview.types import CameraIntrinsics, Measurements
    from woundview.ui.pipeline import load_saved, saved_view

    K6 = CameraIntrinsics(848, 480, 612.5, 611.25, 421.75, 238.5)
    color = np.full((K6.height, K6.width, 3), 180, np.uint8)
    kf = KeyframeImage(7, color, None, np.zeros((K6.height, K6.width), bool), np.eye(4))
    (tmp_path / "measurements.json").write_text(Measurements(area_mm2=100.0).to_json())
    grid_mesh(5).save_ply(tmp_path / "mesh.ply")
    write_keyframe_images([kf], K6, tmp_path)
    rv = saved_view(load_saved(tmp_path))
    assert rv.intrinsics == K6
    assert [k.index for k in rv.keyframes] == [7]
    # a store saved by the first release holds the flat {width, height, fx, fy, cx, cy} layout: still read
    (tmp_path / "keyframes" / "camera.json").write_text(
        json.dumps({"width": 848, "height": 480, "fx": 612.5, "fy": 611.25, "cx": 421.75, "cy": 238.5})
    )
    assert saved_view(load_saved(tmp_path)).intrinsics == K6


def test_the_app_exports_the_pdf_of_the_visit_shown(tmp_path, records):
    pytest.importorskip("fpdf")
    pdfium = pytest.importorskip("pypdfium2")
    actor, _ = records.sign_in("nurse1", "2468", "127.0.0.1")
    c = captured(tmp_path, records)
    assert c.save("P-003", "heel-2", actor=actor).ok
    first = c.saved_visit
    c2 = captured(tmp_path, records)
    assert c2.correct_at_pixel(0, int(K.cx), int(K.cy), "remove", actor, confirm=True).ok
    assert c2.save("P-003", "heel-2", actor=actor).ok and c2.saved_visit != first
    name, pdf = records.export(c.wound_id, "pdf", actor, visit_id=first)
    assert name.endswith(".pdf") and pdf.startswith(b"%PDF-")
    doc = pdfium.PdfDocument(pdf)
    try:
        assert len(doc) == 1
        text = doc[0].get_textpage().get_text_range()
    finally:
        doc.close()
    area = records.store.current_measurement(first)["area_mm2"]
    assert f"{area / 100:.2f} ±" in text and "Version 1 of 1 (current): automatic" in text
    assert any(a["action"] == "export" and a["detail"]["format"] == "pdf" for a in records.store.audit_entries())


def test_a_visit_saved_before_schema_3_keeps_its_numbers_and_its_current_version_moves_right(tmp_path, records):
    """The app of the previous release saved the shown version last ("app version N: label" reasons, each its own
    capture): reopened, the app shows its own numbers, and making another one current names the store's row."""
    from woundview.records.example import write_example_measure_folder

    actor, _ = records.sign_in("nurse1", "2468", "127.0.0.1")
    store = records.store
    wid = store.add_wound(store.create_patient(pseudonym="P-OLD"), "not recorded", label="heel")
    a = write_example_measure_folder(tmp_path / "a", radius_mm=10)
    b = write_example_measure_folder(tmp_path / "b", radius_mm=7)
    s2 = store.save_measurement(
        wid,
        b,
        reason="app version 2: removed a region on image 1",
        source={"kind": "woundview serve", "app_version": 2},
    )
    store.save_measurement(
        wid,
        a,
        visit_id=s2.visit_id,
        reason="app version 1: automatic",
        source={"kind": "woundview serve", "app_version": 1},
    )
    c = captured(tmp_path, records)
    assert c.reopen_saved(s2.visit_id).ok, c.message
    assert [(v.number, v.label, v.store_version) for v in c.versions] == [
        (1, "automatic", 2),
        (2, "removed a region on image 1", 1),
    ]
    assert c.result.number == 1  # the store's current (its version 2) is the app's 1
    assert c.select_version(2).ok and c.save("P-OLD", "heel", actor=actor).ok, c.message
    cur = store.current_measurement(s2.visit_id)
    assert cur["version"] == 1 and cur["reason"].startswith("app version 2:")


def test_versions_markdown_sets_a_re_analysis_beside_its_source_with_its_change_against_the_sdc():
    from woundview.ui.presentation import versions_markdown
    from woundview.ui.records import VersionRow

    vals = {"area_mm2": 500.0, "length_mm": 30.0, "width_mm": 20.0, "max_depth_mm": 3.0}
    rows = [
        VersionRow(7, "2026-11-20", 1, "automatic", True, None, None, "ok", dict(vals), {}),
        VersionRow(
            7,
            "2026-11-20",
            2,
            "re-analysed",
            False,
            "abcdef0123456789",
            1,
            "low_confidence",
            dict(vals, area_mm2=520.0),
            {},
            base_area_mm2=500.0,
            base_sdc_mm2=30.0,
        ),
        VersionRow(
            7,
            "2026-11-20",
            3,
            "re-analysed",
            False,
            "0123456789abcdef",
            1,
            "ok",
            dict(vals, area_mm2=540.0),
            {},
            base_area_mm2=500.0,
            base_sdc_mm2=30.0,
        ),
        VersionRow(8, "2026-12-04", 1, "outline | edited", True, None, None, "ok", dict(vals), {}),
    ]
    md = versions_markdown(rows)
    assert md.count("**Visit of") == 2
    assert "**1 (current)**: automatic" in md
    assert "re-analysis of 1 · pipeline abcdef01" in md
    assert "5.20 (+4.0\u00a0%, within its SDC)" in md  # 20 mm² < SDC 30 mm²
    assert "5.40 (+8.0\u00a0%, beyond its SDC)" in md  # 40 mm² > SDC 30 mm²
    assert "low confidence" in md
    assert "outline &#124; edited" in md  # a "|" in a label does not end its cell
    assert versions_markdown([]) == ""


def test_an_old_saves_app_number_is_read_from_its_reason_with_the_stores_pattern():
    """Saves before the capture kept ``app_version`` wrote "app version N: <label>" as the reason: the app's number
    is read from it with the records store's own pattern (one definition, woundview.records)."""
    r = AppRecords(store=None)  # no capture row to read: only the reason
    assert r._app_version({"capture_id": None, "reason": "app version 3: removed a region on image 1"}) == 3
    assert r._app_version({"capture_id": None, "reason": "removed a region on image 1"}) is None
    assert r._app_version({"capture_id": None, "reason": None}) is None
