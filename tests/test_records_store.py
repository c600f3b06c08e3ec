"""The records store, run as one contract against SQLite and a real PostgreSQL server.

The PostgreSQL server is started by the tests themselves (initdb in a
temporary folder, as the ``postgres`` user when run as root, since PostgreSQL
refuses root); the PostgreSQL cases skip with the reason when it is not installed.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import sqlalchemy as sa
from _pg import _new_pg_database

from woundview.errors import InputError
from woundview.records import Actor, StoreError, import_sessions, models, open_store
from woundview.records.example import write_example_measure_folder
from woundview.records.migrations import LATEST


@pytest.fixture
def store(backend):
    s = open_store(backend[0], backend[1], actor=Actor("tester", "clinician", "pytest"))
    yield s
    s.close()


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("measure")
    return {
        "big": write_example_measure_folder(root / "big", radius_mm=10, depth_mm=3),
        "small": write_example_measure_folder(root / "small", radius_mm=6, depth_mm=2),
        "low": write_example_measure_folder(
            root / "low", radius_mm=9, quality="low_confidence", reasons=["wound touches the image border"]
        ),
        "rejected": write_example_measure_folder(root / "rejected", quality="rejected", reasons=["no wound found"]),
    }


# -- the contract ------------------------------------------------------------------------------------
def test_fresh_store_has_latest_schema_matching_models(store):
    assert store.schema_version() == LATEST
    insp = sa.inspect(store.engine)
    for table in models.metadata.sorted_tables:
        got = {c["name"] for c in insp.get_columns(table.name)}
        assert got == {c.name for c in table.columns}, table.name
    assert store.last_reconcile.ok


def test_sqlite_pragmas(tmp_path):
    with open_store(tmp_path) as s, s.engine.connect() as c:
        assert c.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert c.exec_driver_sql("PRAGMA synchronous").scalar() == 2  # FULL
        assert c.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert c.exec_driver_sql("PRAGMA busy_timeout").scalar() >= 1000


def test_save_and_read_back(store, folders):
    pid = store.create_patient(name="Test Person")
    wid = store.add_wound(pid, "left heel", clock_reference="heel")
    saved = store.save_measurement(wid, folders["big"], visited_at="2024-03-01T09:30:00+01:00")
    row = store.measurement(saved.measurement_id)
    doc = json.loads((folders["big"] / "measurements.json").read_text())
    assert row["area_mm2"] == pytest.approx(doc["area_mm2"])
    assert row["document"]["length_mm"] == doc["length_mm"]
    assert row["algorithm_version"] == "0.1.0" and row["model_version"] == "example-1"
    assert row["version"] == 1 and row["supersedes_id"] is None
    visit = store.visit(saved.visit_id)
    assert visit["visited_at"].isoformat() == "2024-03-01T08:30:00"  # stored as UTC
    files = store.capture_files(saved.capture_id)
    assert {"measurements", "mesh", "wound_bed", "image", "masks/000000.png"} <= set(files)
    from woundview.records.files import sha256_file

    for role, (path, digest) in files.items():
        assert (
            sha256_file(path)
            == digest
            == sha256_file(folders["big"] / path.name if "/" not in role else folders["big"] / role)
        )
    assert row["capture_sha256"] == store.capture(saved.capture_id)["manifest_sha256"]


def test_correction_makes_a_new_version_and_rows_are_frozen(store, folders):
    wid = store.add_wound(store.create_patient(), "sacrum")
    s1 = store.save_measurement(wid, folders["big"])
    s2 = store.correct_measurement(
        s1.measurement_id,
        reason="boundary corrected by clinician",
        values={"area_mm2": 250.0},
        parameters={"boundary": "edited"},
    )
    assert (s2.visit_id, s2.version) == (s1.visit_id, 2)
    old, new = store.measurement(s1.measurement_id), store.measurement(s2.measurement_id)
    assert old["area_mm2"] != 250.0 and new["area_mm2"] == 250.0
    assert new["supersedes_id"] == s1.measurement_id and new["capture_sha256"] == old["capture_sha256"]
    assert new["parameters"]["boundary"] == "edited" and new["created_by"] == "tester"
    assert store.wound_history(wid).points[-1].area_mm2 == 250.0
    with pytest.raises(sa.exc.DBAPIError, match="never changed"):
        with store.engine.begin() as c:
            c.execute(
                models.measurements.update().where(models.measurements.c.id == s1.measurement_id).values(area_mm2=1.0)
            )
    assert store.measurement(s1.measurement_id)["area_mm2"] == old["area_mm2"]
    with pytest.raises(InputError):
        store.correct_measurement(s1.measurement_id, reason=" ", values={"area_mm2": 1.0})


def test_versions_of_one_sweep_are_one_capture_with_an_explicit_current_version(store, folders, tmp_path):
    """The app's three versions saved as shown: numbered, ordered and labelled as given, one capture, the
    second current; history, exports and the files of each version follow the current one; changing it is
    audited (SQLite and PostgreSQL)."""
    from woundview.export import export_source, write_export
    from woundview.records.store import NewVersion

    a = Actor("nurse3", "operator", "192.0.2.3")
    wid = store.add_wound(store.create_patient(pseudonym="P-CUR"), "left heel", label="left-heel", actor=a)
    raw = tmp_path / "raw.png"
    raw.write_bytes((folders["big"] / "image.png").read_bytes())
    vs = [
        NewVersion(folders["big"], "automatic"),
        NewVersion(folders["small"], "removed a region on image 1"),
        NewVersion(folders["low"], "added a region on image 2"),
    ]
    saved = store.save_visit(wid, vs, current=1, capture_files={"capture/color/000000.png": raw}, actor=a)
    assert [s.version for s in saved] == [1, 2, 3] and len({s.capture_id for s in saved}) == 1
    visit = saved[0].visit_id
    rows = store.measurement_versions(visit)
    assert [(r["version"], r["reason"]) for r in rows] == [
        (1, "automatic"),
        (2, "removed a region on image 1"),
        (3, "added a region on image 2"),
    ]
    small = json.loads((folders["small"] / "measurements.json").read_text())
    cur = store.current_measurement(visit)
    assert cur["id"] == saved[1].measurement_id and cur["area_mm2"] == pytest.approx(small["area_mm2"])
    assert store.latest_measurement(visit)["id"] == cur["id"]  # the older name reads the current one
    assert store.wound_history(wid).points[-1].area_mm2 == pytest.approx(small["area_mm2"])
    # each version sees the sweep's raw frame and its own measurements.json
    for s_, folder in zip(saved, ("big", "small", "low")):
        files = store.measurement_files(s_.measurement_id)
        assert "capture/color/000000.png" in files
        assert json.loads(files["measurements"][0].read_text()) == json.loads(
            (folders[folder] / "measurements.json").read_text()
        )
    doc = json.loads(
        write_export(export_source(f"visit:{visit}", store=store), "json", tmp_path / "v.json").read_text()
    )
    (rec,) = doc["records"]
    assert (rec["provenance"]["version"], rec["provenance"]["label"], rec["provenance"]["versions"]) == (
        2,
        "removed a region on image 1",
        3,
    )
    assert rec["measurements"]["area_mm2"] == pytest.approx(small["area_mm2"])
    # no audit row for the first current version of a new visit beyond its save rows; a change has one
    acts = [r["action"] for r in store.audit_entries(wound_id=wid)]
    assert acts == ["add_wound", "add_visit"] + ["save_measurement"] * 3
    assert [r["detail"]["current"] for r in store.audit_entries(action="save_measurement") if r["wound_id"] == wid] == [
        False,
        True,
        False,
    ]
    assert store.set_current_version(visit, 3, actor=a) == saved[2].measurement_id
    (change,) = store.audit_entries(action="set_current_version")
    assert (change["actor"], change["detail"]["version"], change["detail"]["previous_version"]) == ("nurse3", 3, 2)
    assert store.wound_history(wid).points[-1].quality_status == "low_confidence"
    with pytest.raises(StoreError, match="no version 4"):
        store.set_current_version(visit, 4, actor=a)
    # a later version added to the same capture (a correction after the save) becomes current
    more = store.save_visit(
        wid, [NewVersion(folders["big"], "bed 2")], current=0, visit_id=visit, capture_id=saved[0].capture_id, actor=a
    )
    assert more[0].version == 4 and store.current_measurement(visit)["version"] == 4
    assert "capture/color/000000.png" in store.measurement_files(more[0].measurement_id)
    # a correction made in the store shows the files of the version it supersedes, and becomes current
    c = store.correct_measurement(saved[0].measurement_id, reason="area checked", values={"area_mm2": 300.0})
    assert store.current_measurement(visit)["id"] == c.measurement_id
    assert json.loads(store.measurement_files(c.measurement_id)["measurements"][0].read_text())[
        "area_mm2"
    ] == pytest.approx(json.loads((folders["big"] / "measurements.json").read_text())["area_mm2"])
    # deleting the patient removes what points at its versions too
    counts = store.delete_patient(store.find_patient("P-CUR"), actor=a)
    assert counts["measurements"] == 5


def test_audit_log_is_append_only_and_says_who(store, folders):
    a = Actor("nurse7", "operator", "192.0.2.7")
    pid = store.create_patient(actor=a)
    wid = store.add_wound(pid, "left shin", actor=a)
    store.save_measurement(wid, folders["small"], actor=a)
    rows = store.audit_entries(wound_id=wid)
    assert [r["action"] for r in rows] == ["add_wound", "add_visit", "save_measurement"]
    assert all((r["actor"], r["role"], r["origin"]) == ("nurse7", "operator", "192.0.2.7") for r in rows)
    n = len(store.audit_entries())
    for stmt in (models.audit_log.update().values(actor="someone else"), models.audit_log.delete()):
        with pytest.raises(sa.exc.DBAPIError, match="append-only"):
            with store.engine.begin() as c:
                c.execute(stmt)
    if store.dialect == "postgresql":
        with pytest.raises(sa.exc.DBAPIError, match="append-only"):
            with store.engine.begin() as c:
                c.exec_driver_sql("TRUNCATE audit_log")
    assert len(store.audit_entries()) == n
    assert all(r["actor"] == "nurse7" for r in store.audit_entries(wound_id=wid))


def test_operator_accounts(store):
    store.create_operator("nurse1", "2468", "operator", display_name="Nurse One")
    with store.engine.connect() as c:
        h = c.execute(sa.select(models.operators.c.secret_hash)).scalar()
    assert h.startswith("scrypt$") and "2468" not in h
    assert store.authenticate("nurse1", "2468", origin="tablet") == Actor("nurse1", "operator", "tablet")
    assert store.authenticate("nurse1", "1357") is None
    assert store.authenticate("nobody", "2468") is None
    assert [r["action"] for r in store.audit_entries()][-3:] == ["login", "login_failed", "login_failed"]
    with pytest.raises(StoreError):
        store.create_operator("nurse1", "9999", "operator")
    with pytest.raises(InputError):
        store.create_operator("x", "1", "operator")
    with pytest.raises(InputError):
        store.create_operator("y", "12345", "superuser")


def test_observations_checked(store, folders):
    wid = store.add_wound(store.create_patient(), "right heel", clock_reference="heel")
    vid = store.save_measurement(wid, folders["small"]).visit_id
    store.add_observation(
        vid,
        undermining=[{"depth_mm": 15, "from_clock": 12, "to_clock": 3}],
        tunnelling=[{"depth_mm": 20, "clock": 6}],
        tissue={"granulation": 70, "slough": 30},
        exudate_amount="moderate",
        exudate_type="serous",
    )
    (o,) = store.observations(vid)
    assert o["undermining"] == [{"depth_mm": 15.0, "from_clock": 12, "to_clock": 3}]
    assert o["tunnelling"] == [{"depth_mm": 20.0, "clock": 6}] and o["exudate_amount"] == "moderate"
    for bad in (
        {"undermining": [{"depth_mm": 5, "from_clock": 13, "to_clock": 2}]},
        {"tunnelling": [{"depth_mm": 5, "clock": 0}]},
        {"tissue": {"granulation": 80, "slough": 40}},
        {"tissue": {"bone": 10}},
        {"exudate_amount": "lots"},
    ):
        with pytest.raises(InputError):
            store.add_observation(vid, **bad)


def test_history_through_the_store(store, folders):
    wid = store.add_wound(store.create_patient(), "left heel")
    store.save_measurement(wid, folders["big"], visited_at="2024-01-01T10:00:00Z")
    store.save_measurement(wid, folders["rejected"], visited_at="2024-01-15T10:00:00Z")
    store.save_measurement(wid, folders["small"], visited_at="2024-01-29T10:00:00Z")
    h = store.wound_history(wid)
    assert [p.quality_status for p in h.points] == ["ok", "rejected", "ok"]
    a0 = json.loads((folders["big"] / "measurements.json").read_text())["area_mm2"]
    a1 = json.loads((folders["small"] / "measurements.json").read_text())["area_mm2"]
    assert h.points[2].par_pct == pytest.approx(100 * (a0 - a1) / a0)
    assert h.points[2].days == pytest.approx(28.0)
    assert h.rules[0].status == "met" and h.flags == []
    with pytest.raises(StoreError):
        store.wound_history(99999)


def test_delete_patient_is_complete_and_audited(store, folders, backend):
    keep = store.create_patient(name="Keep Person")
    kw = store.add_wound(keep, "left heel")
    store.save_measurement(kw, folders["small"])
    gone = store.create_patient(
        pseudonym="P-PLANTED77", name="Zebediah Plantedname", external_ref="MRN-PLANT-4711", birth_date="1941-02-03"
    )
    gw = store.add_wound(gone, "right hip")
    s = store.save_measurement(gw, folders["big"], device={"name": "D435", "serial": "SN-PLANT-0042"})
    store.add_observation(s.visit_id, note="Zebediah says it itches")
    store.correct_measurement(s.measurement_id, reason="fix", values={"area_mm2": 1.0})
    counts = store.delete_patient(gone, actor=Actor("admin1", "admin", "desk"))
    assert counts["measurements"] == 2 and counts["visits"] == 1 and counts["observations"] == 1
    assert not (store.files.root / "P-PLANTED77").exists()
    planted = ("P-PLANTED77", "Zebediah", "MRN-PLANT-4711", "SN-PLANT-0042", "1941-02-03")
    with store.engine.connect() as c:
        for table in models.metadata.sorted_tables:
            dump = json.dumps([list(map(str, r)) for r in c.execute(sa.select(table)).all()])
            for p in planted:
                assert p not in dump, (table.name, p)
    if backend[1] is None:  # the SQLite files themselves hold no trace (secure_delete + WAL truncated)
        for f in backend[0].glob("woundview.sqlite*"):
            raw = f.read_bytes()
            for p in planted:
                assert p.encode() not in raw, (f.name, p)
    (entry,) = store.audit_entries(action="delete_patient")
    assert (entry["actor"], entry["patient_id"]) == ("admin1", gone)
    assert store.wound_history(kw).points and store.patient(keep)["name"] == "Keep Person"
    assert store.reconcile().ok
    with pytest.raises(StoreError):
        store.patient(gone)


def test_reconcile_removes_stray_tmp_and_reports_missing_and_damaged(backend, folders):
    s = open_store(*backend)
    wid = s.add_wound(s.create_patient(), "left heel")
    saved = s.save_measurement(wid, folders["big"])
    files = s.capture_files(saved.capture_id)
    files["mesh"][0].write_bytes(b"ply\nbroken")
    files["poses"][0].unlink()
    stray = files["measurements"][0].parent / "mesh.ply.tmp"
    stray.write_bytes(b"half")
    s.close()
    s = open_store(*backend, stale_age_s=0)
    r = s.last_reconcile
    assert not r.ok and not stray.exists()
    assert [Path(x).name for x in r.files.damaged] == ["mesh.ply"]
    assert [Path(x).name for x in r.files.missing] == ["poses.txt"]
    assert r.files.removed_tmp
    s.close()


def test_import_session_folders(store, folders, tmp_path):
    sessions = tmp_path / "sessions"
    for i, (name, when) in enumerate((("big", "2024-02-01T10:00:00Z"), ("small", "2024-02-29T10:00:00Z"))):
        d = sessions / f"s{i}"
        shutil.copytree(folders[name], d / "measure")
        (d / "session.json").write_text(
            json.dumps(
                {
                    "schema": "woundview/session/1",
                    "id": f"sess-{i}",
                    "patient": {"pseudonym": "P-UI0001"},
                    "wound": {"label": "W1", "body_site": "left heel", "clock_reference": "heel"},
                    "visited_at": when,
                    "operator": "nurse1",
                    "device": {"name": "Intel RealSense D435", "serial": "123"},
                    "measure_dir": "measure",
                    "observations": [{"exudate_amount": "small"}] if i == 0 else [],
                }
            )
        )
    bad = sessions / "broken"
    bad.mkdir(parents=True)
    (bad / "session.json").write_text("{not json")
    results = import_sessions(store, sessions)
    assert sorted(r.status for r in results) == ["failed", "imported", "imported"]
    pid = store.find_patient("P-UI0001")
    (w,) = store.wounds_of(pid)
    h = store.wound_history(w["id"])
    assert len(h.points) == 2 and h.points[1].days == pytest.approx(28.0)
    assert store.observations(h.points[0].visit_id)[0]["exudate_amount"] == "small"
    again = import_sessions(store, sessions)
    assert sorted(r.status for r in again) == ["failed", "skipped", "skipped"]
    assert len(store.wound_history(w["id"]).points) == 2


def test_import_session_as_the_app_saves_it(store, folders, tmp_path):
    """sessions/<patient>/<wound>/<stamp>/ with v1, v2 … and capture/, as woundview/ui/controller.py writes."""
    stamp = tmp_path / "sessions" / "PAT-01" / "heel.left" / "20240301-093000"
    shutil.copytree(folders["big"], stamp / "v1")
    shutil.copytree(folders["small"], stamp / "v2")
    shutil.copytree(folders["low"], stamp / "v3")
    (stamp / "capture" / "color").mkdir(parents=True)
    (stamp / "capture" / "color" / "000000.jpg").write_bytes(b"jpeg bytes")
    (stamp / "capture" / "intrinsics.json").write_text("{}")
    (stamp / "session.json").write_text(
        json.dumps(
            {
                "schema": "woundview/session/1",
                "patient_id": "PAT-01",
                "wound_id": "heel.left",
                "saved_at": "2024-03-01T09:30:00",
                "source": "replay",
                "shown_version": 2,
                "software": "0.1.0",
                "versions": [
                    {
                        "version": n,
                        "label": lab,
                        "created": f"2024-03-01T09:2{n}:00",
                        "processing_s": 1.0,
                        "folder": f"v{n}",
                    }
                    for n, lab in ((1, "measured"), (2, "boundary edited"), (3, "bed 2"))
                ],
            }
        )
    )
    unfinished = tmp_path / "sessions" / "PAT-01" / "heel.left" / "20240302-093000.tmp"
    shutil.copytree(stamp, unfinished)
    (r,) = import_sessions(store, tmp_path / "sessions")
    assert r.status == "imported", r.message
    versions = store.measurement_versions(r.visit_id)
    assert [v["version"] for v in versions] == [1, 2, 3]
    area = lambda name: json.loads((folders[name] / "measurements.json").read_text())["area_mm2"]  # noqa: E731
    # the version shown when the app saved is the visit's current one
    assert [v["area_mm2"] for v in versions] == pytest.approx([area("big"), area("low"), area("small")])
    assert store.wound_history(r.wound_id).points[0].area_mm2 == pytest.approx(area("small"))
    assert store.wound(r.wound_id)["label"] == "heel.left" and store.wound(r.wound_id)["body_site"] == "not recorded"
    roles = set(store.capture_files(versions[0]["capture_id"]))
    assert {"capture/color/000000.jpg", "capture/intrinsics.json", "mesh"} <= roles
    assert not any(k.startswith("capture/") for k in store.capture_files(versions[1]["capture_id"]))
    assert import_sessions(store, tmp_path / "sessions")[0].status == "skipped"


def test_refuses_newer_schema_and_damaged_database(tmp_path):
    with open_store(tmp_path / "a") as s, s.engine.begin() as c:
        c.exec_driver_sql(f"PRAGMA user_version = {LATEST + 1}")
    with pytest.raises(StoreError, match="newer"):
        open_store(tmp_path / "a")
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "woundview.sqlite").write_bytes(b"this is not a database" * 100)
    with pytest.raises(StoreError):
        open_store(tmp_path / "b")


def test_unknown_references_are_clear_errors(store, folders):
    with pytest.raises(StoreError, match="wound 4242"):
        store.save_measurement(4242, folders["big"])
    with pytest.raises(StoreError, match="patient 4242"):
        store.add_wound(4242, "heel")
    from woundview.errors import CaptureError

    with pytest.raises(CaptureError, match="measurements.json"):
        store.save_measurement(store.add_wound(store.create_patient(), "heel"), folders["big"].parent)


def test_concurrent_saves_from_threads_and_two_stores(store, backend, folders):
    import threading

    wid = store.add_wound(store.create_patient(), "left heel")
    other = open_store(*backend)
    errors = []

    def work(s):
        try:
            for _ in range(3):
                s.save_measurement(wid, folders["small"])
        except Exception as exc:
            errors.append(repr(exc))

    threads = [threading.Thread(target=work, args=(s,)) for s in (store, store, other, other)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    other.close()
    assert errors == []
    assert len(store.wound_history(wid).points) == 12
    assert len({e["detail"]["visit_id"] for e in store.audit_entries(action="save_measurement")}) == 12
    assert store.reconcile().ok


def test_postgresql_migrates_from_schema_one_with_a_backup(request, tmp_path):
    """The first schema on PostgreSQL (built by step 1 alone), with rows, migrated by opening the store."""
    pg = request.getfixturevalue("pg_server")
    from woundview.records.migrations import migrate

    url = _new_pg_database(pg)
    eng = sa.create_engine(url)
    migrate(eng, target=1)
    with eng.begin() as c:
        c.exec_driver_sql("INSERT INTO patients (pseudonym, created_at) VALUES ('P-OLD1', now())")
        c.exec_driver_sql(
            "INSERT INTO wounds (patient_id, label, body_site, clock_reference, created_at) "
            "SELECT id, 'W1', 'sacrum', 'head', now() FROM patients"
        )
        c.exec_driver_sql(
            "INSERT INTO audit_log (at, actor, role, action, origin, detail) "
            "VALUES (now(), 'old', 'system', 'create_patient', 'here', '{}')"
        )
    eng.dispose()
    with open_store(tmp_path / "data", url) as s:
        assert s.schema_version() == LATEST
        assert s.find_patient("P-OLD1") is not None
        pid = s.create_patient(pseudonym="P-" + "x" * 62)  # 64 characters since schema 2
        assert s.add_wound(pid, "heel", label="L" * 64)
        dumps = list((tmp_path / "data" / "backups").glob("*-schema1-*.sql"))
        from woundview.records.migrations import _pg_dump

        if _pg_dump() is not None:
            assert len(dumps) == 1 and "P-OLD1" in dumps[0].read_text()
        with pytest.raises(sa.exc.DBAPIError, match="append-only"):
            with s.engine.begin() as c:
                c.execute(models.audit_log.delete())
