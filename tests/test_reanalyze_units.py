"""The re-analysis's parts that need no cluster: the fingerprint, the scheduler address, the plan over the store's
older layouts, a worker that computes with another model, the store's invariants around added versions, and what a
de-identified export keeps of a re-analysis."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import sqlalchemy as sa

from woundview.errors import InputError
from woundview.pipeline.options import INHERITED, MeasureOptions
from woundview.reanalysis import Selection, pipeline_fingerprint, plan_reanalysis
from woundview.reanalysis.run import ClusterError, check_scheduler_address, probe_scheduler
from woundview.records import Actor, open_store
from woundview.records import models as m
from woundview.records.example import write_example_measure_folder

ROOT = Path(__file__).resolve().parents[1]


def test_the_fingerprint_names_one_computation():
    base = pipeline_fingerprint(MeasureOptions())
    assert base.id == pipeline_fingerprint(MeasureOptions()).id  # nothing random in it
    assert base.id == pipeline_fingerprint(MeasureOptions(keyframes=4)).id  # 4 is the default
    assert base.id != pipeline_fingerprint(MeasureOptions(keyframes=5)).id
    assert base.id != pipeline_fingerprint(MeasureOptions(mesher="poisson")).id
    # the same options, but registration forced rather than each version's own: another run
    assert base.id != pipeline_fingerprint(MeasureOptions(), set(INHERITED) - {"registration"}).id
    assert base.parts["model_sha256"] and len(base.parts["source_sha256"]) == 64
    assert base.label.startswith("woundview ") and base.id in base.label and len(base.label) <= 80


def test_another_model_file_is_another_fingerprint(tmp_path):
    from woundview.segmentation import default_model_path

    shipped = default_model_path()
    copy = tmp_path / shipped.name
    copy.write_bytes(shipped.read_bytes())
    (tmp_path / (shipped.name + ".json")).write_bytes(Path(str(shipped) + ".json").read_bytes())
    assert pipeline_fingerprint(MeasureOptions(model=str(copy))).id == pipeline_fingerprint(MeasureOptions()).id
    copy.write_bytes(shipped.read_bytes() + b"\0")
    assert pipeline_fingerprint(MeasureOptions(model=str(copy))).id != pipeline_fingerprint(MeasureOptions()).id
    with pytest.raises(InputError, match="no such model file"):
        pipeline_fingerprint(MeasureOptions(model=str(tmp_path / "none.onnx")))


@pytest.mark.parametrize(
    "bad",
    ["tcp://", "tcp://host", "tcp://host:notaport", "foo://host:1", "tcp://[::1", "host:8786", "tcp://host:8786/path"],
)
def test_a_malformed_scheduler_address_is_refused_by_name(bad):
    with pytest.raises(InputError, match="--scheduler"):
        check_scheduler_address(bad)


def test_nothing_listening_is_said_quickly():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    with pytest.raises(ClusterError, match=f"scheduler tcp://127.0.0.1:{port}: not reachable"):
        probe_scheduler(f"tcp://127.0.0.1:{port}")
    assert time.monotonic() - t0 < 10


def test_cli_malformed_scheduler_is_one_line_without_a_traceback(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run(
        [sys.executable, "-m", "woundview", "reanalyze", "--data", str(tmp_path), "--all", "--scheduler", "tcp://"],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert r.returncode == 1
    assert "--scheduler 'tcp://': expected tcp://HOST:PORT" in r.stderr
    assert "Traceback" not in r.stderr and "Exception ignored" not in r.stderr


@pytest.fixture
def store(tmp_path):
    s = open_store(tmp_path / "data", actor=Actor("tester", "clinician", "pytest"))
    yield s
    s.close()


def _sweep(tmp_path: Path) -> dict[str, Path]:
    d = tmp_path / "sweep"
    (d / "color").mkdir(parents=True)
    (d / "color" / "000000.png").write_bytes(b"png")
    (d / "camera_intrinsic.json").write_text("{}")
    return {f"capture/{p.relative_to(d).as_posix()}": p for p in sorted(d.rglob("*")) if p.is_file()}


def test_a_version_added_to_a_visit_without_a_current_one_does_not_become_current(store, tmp_path):
    pid = store.create_patient(pseudonym="P-1")
    wid = store.add_wound(pid, "left heel")
    f1 = write_example_measure_folder(tmp_path / "v1")
    f2 = write_example_measure_folder(tmp_path / "v2", radius_mm=11)
    s1 = store.save_measurement(wid, f1, extra_files=_sweep(tmp_path))
    with store.engine.begin() as c:  # a visit saved before current versions were recorded
        c.execute(m.visits.update().values(current_measurement_id=None))
    s2 = store.save_measurement(
        wid, f2, visit_id=s1.visit_id, capture_id=s1.capture_id, make_current=False, reason="re-analysed by test"
    )
    assert store.current_measurement(s1.visit_id)["id"] == s1.measurement_id  # not the newest
    acts = [(a["action"], a["detail"].get("version")) for a in store.audit_entries()]
    assert ("set_current_version", 1) in acts  # pinned, audited
    assert s2.version == 2


def test_the_plan_reads_stores_from_before_schema_3_and_imported_sessions(store, tmp_path):
    pid = store.create_patient(pseudonym="P-2")
    wid = store.add_wound(pid, "sacrum")
    s1 = store.save_measurement(wid, write_example_measure_folder(tmp_path / "a"), extra_files=_sweep(tmp_path))
    # an imported session's later version: a capture of its own, without the raw frames
    s2 = store.save_measurement(
        wid,
        write_example_measure_folder(tmp_path / "b", radius_mm=9),
        visit_id=s1.visit_id,
        reason="imported from a session folder: removed a region on image 1",
    )
    assert s2.capture_id != s1.capture_id
    with store.engine.begin() as c:  # files recorded before schema 3: no version named
        c.execute(
            m.capture_files.update().where(m.capture_files.c.capture_id == s1.capture_id).values(measurement_id=None)
        )
    fp = pipeline_fingerprint(MeasureOptions()).id
    plan = plan_reanalysis(store, Selection(all=True), MeasureOptions(), fp)
    assert not plan.not_sources, plan.not_sources
    jobs = {j.measurement_id: j for j in plan.todo}
    assert set(jobs) == {s1.measurement_id, s2.measurement_id}
    assert all(j.capture_id == s1.capture_id for j in jobs.values())  # both run on the visit's sweep
    assert set(jobs[s1.measurement_id].capture_files) == {"capture/color/000000.png", "capture/camera_intrinsic.json"}


def test_a_worker_with_another_model_refuses_the_job(store, tmp_path):
    from woundview.reanalysis.task import run_job

    pid = store.create_patient(pseudonym="P-3")
    wid = store.add_wound(pid, "heel")
    store.save_measurement(wid, write_example_measure_folder(tmp_path / "a"), extra_files=_sweep(tmp_path))
    fp = pipeline_fingerprint(MeasureOptions())
    plan = plan_reanalysis(
        store,
        Selection(all=True),
        MeasureOptions(),
        fp.id,
        expect={
            "model_sha256": "0" * 64,
            "libraries": fp.parts["libraries"],
            "source_sha256": fp.parts["source_sha256"],
        },
    )
    res = run_job(plan.todo[0], str(store.data_dir))
    assert "differs from the run's (SHA-256 000000000000)" in res["error"]
    plan = plan_reanalysis(
        store,
        Selection(all=True),
        MeasureOptions(),
        fp.id,
        expect={"libraries": dict(fp.parts["libraries"], numpy="0.0")},
    )
    assert "libraries differ: numpy" in run_job(plan.todo[0], str(store.data_dir))["error"]
    # the same model file with another description (threshold, edge σ calibration) is another computation
    plan = plan_reanalysis(
        store,
        Selection(all=True),
        MeasureOptions(),
        fp.id,
        expect={"model_sha256": fp.parts["model_sha256"], "model_spec_sha256": "1" * 64},
    )
    err = run_job(plan.todo[0], str(store.data_dir))["error"]
    assert "the model description" in err and "differs from the run's (SHA-256 111111111111" in err


def test_an_interrupted_version_save_leaves_nothing_after_the_next_open(store, tmp_path):
    pid = store.create_patient(pseudonym="P-4")
    wid = store.add_wound(pid, "heel")
    s1 = store.save_measurement(wid, write_example_measure_folder(tmp_path / "a"), extra_files=_sweep(tmp_path))
    folder = store.capture(s1.capture_id)["folder"]
    orphan = store.files.root / folder / "deadbeef" / "mesh.ply"  # a version save killed before its commit
    orphan.parent.mkdir(parents=True)
    orphan.write_bytes(b"ply")
    work = store.data_dir / "woundview-reanalysis-abc123"
    work.mkdir()
    (work / "mesh.ply").write_bytes(b"ply")
    old = time.time() - 3600
    for p in (orphan, work):
        os.utime(p, (old, old))
    kept = store.files.root / folder / "measurements.json"
    rep = store.reconcile(stale_age_s=300)
    assert f"{folder}/deadbeef/mesh.ply" in rep.removed_orphans and not orphan.exists()
    assert not work.exists()
    assert kept.is_file() and rep.files.ok


def test_a_deidentified_export_keeps_no_host_or_model_folder_of_a_re_analysis(store, tmp_path):
    from woundview.export import export_source
    from woundview.export.source import deidentify

    pid = store.create_patient(pseudonym="P-5", name="Jane Example")
    wid = store.add_wound(pid, "heel")
    s1 = store.save_measurement(wid, write_example_measure_folder(tmp_path / "a"), extra_files=_sweep(tmp_path))
    store.save_measurement(
        wid,
        write_example_measure_folder(tmp_path / "b"),
        visit_id=s1.visit_id,
        capture_id=s1.capture_id,
        make_current=True,
        parameters={
            "options": {"model": "/home/clinic-ward-7/models/m.onnx"},
            "reanalysis": {
                "fingerprint": "abcd",
                "worker": "ward7-pc.clinic.example:1234",
                "seconds": 3.1,
                "of_version": 1,
            },
        },
    )
    src = export_source(f"wound:{wid}", store=store, versions="all")
    text = json.dumps([deidentify(r).provenance for r in src.records], default=str)
    assert "ward7" not in text and "clinic-ward-7" not in text and "Jane" not in text
    assert '"model": "m.onnx"' in text and '"fingerprint": "abcd"' in text


def test_store_add_of_a_bad_capture_creates_no_patient(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    bad = tmp_path / "notes.txt"
    bad.write_text("not a capture")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "woundview",
            "store",
            "add",
            str(bad),
            "--patient",
            "P-77",
            "--wound",
            "W1",
            "--data",
            str(tmp_path / "data"),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == 1 and "notes.txt" in r.stderr and "Traceback" not in r.stderr
    eng = sa.create_engine(f"sqlite:///{tmp_path / 'data' / 'woundview.sqlite'}")
    with eng.connect() as c:
        assert c.execute(sa.text("SELECT count(*) FROM patients")).scalar() == 0
    eng.dispose()
