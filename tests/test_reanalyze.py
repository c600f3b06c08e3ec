"""``woundview store add`` and ``woundview reanalyze`` against a real Dask cluster, on SQLite and PostgreSQL.

Six phantom captures (family members, 12 frames each) are measured once by ``woundview measure`` (the command, in
its own processes); the stores are filled with ``store add --from-measure`` of those outputs, so that every number
a re-analysis stores can be held to the command's own, bit for bit.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import sqlalchemy as sa

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
WV = [sys.executable, "-m", "woundview"]
SEEDS = (3101, 3102, 3103, 3104, 3105, 3106)
FRAMES = 12
NUMBER_KEYS = (
    "perimeter_mm",
    "area_mm2",
    "box_length_mm",
    "box_width_mm",
    "box_depth_mm",
    "length_mm",
    "width_mm",
    "max_depth_mm",
    "mean_depth_mm",
    "volume_mm3",
)


def _env(**extra):
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), **extra)


def wv(*args, timeout=600, **kw):
    return subprocess.run(
        [*WV, *map(str, args)], capture_output=True, text=True, timeout=timeout, env=_env(), cwd=ROOT, **kw
    )


def numbers(doc: dict) -> dict:
    """What a measurement says: its values, 1σ, SDC, statuses and reasons (not its timings)."""
    q = doc["quality"]
    return {
        "values": {k: doc.get(k) for k in NUMBER_KEYS},
        "uncertainty": doc.get("uncertainty"),
        "sdc": doc.get("area_sdc_mm2"),
        "status": q["status"],
        "reasons": q.get("reasons"),
        "by_measure": q.get("by_measure"),
    }


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    """{seed: (capture folder, its `woundview measure` output)}, two measures at a time."""
    from woundview.phantom.output import write_member

    root = tmp_path_factory.mktemp("reanalyze")
    caps = {s: write_member(root / f"cap{s}", s, frames=FRAMES) for s in SEEDS}
    out = {s: root / f"measured{s}" for s in SEEDS}
    todo = list(SEEDS)
    while todo:
        batch, todo = todo[:2], todo[2:]
        procs = [
            subprocess.Popen(
                [*WV, "measure", str(caps[s]), "--out", str(out[s])],
                env=_env(),
                cwd=ROOT,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for s in batch
        ]
        for s, p in zip(batch, procs):
            _, err = p.communicate(timeout=600)
            assert p.returncode in (0, 1), err  # 1: rejected (still a result to compare)
            assert (out[s] / "measurements.json").is_file(), err
    return {s: (caps[s], out[s]) for s in SEEDS}


def _registered(measured) -> int:
    """The first seed whose measurement has a surface (12-frame sweeps sometimes lose registration: rejected)."""
    for s in SEEDS:
        if json.loads((measured[s][1] / "measurements.json").read_text()).get("reference_frame") is not None:
            return s
    raise AssertionError("no seed of the fixture registered")


def _fill(data: Path, url: str | None, measured, seeds=SEEDS) -> None:
    db = ["--database", url] if url else []
    for i, s in enumerate(seeds):
        cap, mout = measured[s]
        r = wv(
            "store",
            "add",
            cap,
            "--patient",
            f"P-{i % 3:03d}",
            "--wound",
            f"W{i // 3 + 1}",
            "--data",
            data,
            *db,
            "--from-measure",
            mout,
            "--visit-date",
            f"2026-11-{10 + i:02d}",
        )
        assert "stored:" in r.stdout, r.stderr
        rejected = "status rejected" in r.stdout
        assert r.returncode == (1 if rejected else 0), r.stderr  # a rejected result is stored, exit 1 as measure


def _engine(data: Path, url: str | None):
    return sa.create_engine(url or f"sqlite:///{data / 'woundview.sqlite'}")


def _rows(eng, table: str) -> list[dict]:
    with eng.connect() as c:
        return [
            json.loads(json.dumps(dict(r), default=str, sort_keys=True))
            for r in c.execute(sa.text(f"SELECT * FROM {table} ORDER BY id")).mappings()
        ]


def _reanalysed(eng) -> list[dict]:
    out = []
    for r in _rows(eng, "measurements"):
        p = json.loads(r["parameters"]) if isinstance(r["parameters"], str) else r["parameters"]
        if isinstance(p, dict) and "reanalysis" in p:
            out.append({**r, "parameters": p})
    return out


def _children(pid: int) -> list[int]:
    import psutil

    try:
        return [c.pid for c in psutil.Process(pid).children(recursive=True)]
    except psutil.NoSuchProcess:
        return []


def _wait_gone(pids: list[int], timeout: float) -> list[int]:
    import psutil

    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        alive = [p for p in pids if psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE]
        if not alive:
            return []
        time.sleep(0.2)
    return alive


def test_sigkilled_run_resumes_to_exactly_one_new_version_each_bit_identical_and_old_rows_untouched(backend, measured):
    data, url = backend
    db = ["--database", url] if url else []
    _fill(data, url, measured)
    eng = _engine(data, url)
    before_m, before_a = _rows(eng, "measurements"), _rows(eng, "audit_log")
    assert len(before_m) == 6

    # a run SIGKILLed once 3 results are stored
    proc = subprocess.Popen(
        [*WV, "reanalyze", "--data", str(data), *db, "--all", "--workers", "2"],
        env=_env(),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    kids: set[int] = set()
    t0 = time.monotonic()
    try:
        while len(_reanalysed(eng)) < 3:
            kids.update(_children(proc.pid))
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() - t0 < 400, "3 results not stored in time"
            time.sleep(0.1)
        kids.update(_children(proc.pid))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    left = _wait_gone(sorted(kids), 30)  # its worker processes go with it
    for p in left:
        os.kill(p, signal.SIGKILL)
    assert not left, f"worker processes outlived the killed client: {left}"
    after_kill = len(_reanalysed(eng))
    assert 3 <= after_kill < 6

    # the next run finishes the rest
    r = wv("reanalyze", "--data", data, *db, "--all", "--workers", "2", "--summary", data.parent / "s1")
    assert r.returncode == 0, r.stderr
    assert f"{6 - after_kill} version(s) to measure, {after_kill} already re-analysed" in r.stderr
    new = _reanalysed(eng)
    assert len(new) == 6
    assert sorted(n["parameters"]["reanalysis"]["of_measurement_id"] for n in new) == [m["id"] for m in before_m]
    assert len({n["parameters"]["reanalysis"]["fingerprint"] for n in new}) == 1

    # a third run adds nothing
    r = wv("reanalyze", "--data", data, *db, "--all", "--workers", "2", "--summary", data.parent / "s2")
    assert r.returncode == 0, r.stderr
    assert "0 version(s) to measure, 6 already re-analysed" in r.stderr
    assert len(_reanalysed(eng)) == 6

    # old versions and their audit entries byte-identical; no version became current
    after_m, after_a = _rows(eng, "measurements"), _rows(eng, "audit_log")
    assert after_m[:6] == before_m
    assert after_a[: len(before_a)] == before_a
    with eng.connect() as c:
        cur = sorted(r[0] for r in c.execute(sa.text("SELECT current_measurement_id FROM visits")))
    assert cur == sorted(m["id"] for m in before_m)

    # every new version's numbers bit-identical to `woundview measure` of its capture
    by_old = {m["id"]: m for m in before_m}
    for n in new:
        old = by_old[n["parameters"]["reanalysis"]["of_measurement_id"]]
        seed = SEEDS[old["visit_id"] - 1]
        want = numbers(json.loads((measured[seed][1] / "measurements.json").read_text()))
        doc = json.loads(n["document"]) if isinstance(n["document"], str) else n["document"]
        assert numbers(doc) == want, f"capture of seed {seed}"
        assert n["capture_id"] == old["capture_id"] and n["visit_id"] == old["visit_id"]
        assert n["version"] == 2

    # the summary compares old with new: identical numbers, no status changed
    summary = json.loads((data.parent / "s2" / "summary.json").read_text())
    assert summary["pairs"] == 6 and summary["skipped"] == 6 and summary["stored"] == 0
    rel = summary["numbers"]["area_mm2"]["relative_change"]
    with_area = sum(r["area_mm2_old"] is not None for r in summary["rows"])
    assert rel["n"] == with_area and rel["identical"] == with_area and with_area >= 3  # rejected ones have none
    assert summary["numbers"]["area_mm2"]["status_changed"] == 0
    assert summary["area_moved_beyond_sdc"] == []
    assert (data.parent / "s2" / "summary.csv").read_text().count("\n") == 7
    eng.dispose()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_cluster_started_with_dask_scheduler_and_dask_worker(tmp_path, measured):
    dask_cli = Path(sys.executable).with_name("dask")
    if not dask_cli.is_file():
        pytest.skip(f"{dask_cli}: the dask command is not installed beside this Python")
    data = tmp_path / "data"
    _fill(data, None, measured, seeds=SEEDS[:2])
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = _env()
    sched = subprocess.Popen(
        [str(dask_cli), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
        env=env,
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    workers = subprocess.Popen(
        [str(dask_cli), "worker", addr, "--nworkers", "2", "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1"],
        env=env,
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        from distributed import Client

        with Client(addr, timeout=60) as c:
            c.wait_for_workers(2, timeout=120)
            worker_pids = set(c.run(os.getpid).values())
        r = wv("reanalyze", "--data", data, "--all", "--scheduler", addr, "--summary", tmp_path / "s")
        assert r.returncode == 0, r.stderr
        eng = _engine(data, None)
        new = _reanalysed(eng)
        assert len(new) == 2
        used = {int(n["parameters"]["reanalysis"]["worker"].rsplit(":", 1)[1]) for n in new}
        assert used <= worker_pids  # measured by the `dask worker` processes, not by the client
        for n in new:
            seed = SEEDS[n["visit_id"] - 1]
            want = numbers(json.loads((measured[seed][1] / "measurements.json").read_text()))
            doc = json.loads(n["document"]) if isinstance(n["document"], str) else n["document"]
            assert numbers(doc) == want
        eng.dispose()
    finally:
        for p in (workers, sched):
            os.killpg(p.pid, signal.SIGTERM)
        for p in (workers, sched):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)


def test_an_unreachable_scheduler_is_said_within_10_s_and_nothing_is_stored(tmp_path, measured):
    data = tmp_path / "data"
    _fill(data, None, measured, seeds=SEEDS[:1])
    port = _free_port()
    t0 = time.monotonic()
    r = wv("reanalyze", "--data", data, "--all", "--scheduler", f"tcp://127.0.0.1:{port}", timeout=60)
    took = time.monotonic() - t0
    assert r.returncode == 1
    assert f"scheduler tcp://127.0.0.1:{port}: not reachable" in r.stderr
    assert "Traceback" not in r.stderr
    assert took < 10 + 3, took  # the command's own start-up (imports) beside the 8 s connect limit
    assert _reanalysed(_engine(data, None)) == []

    # without --make-current the current version stays; with it, the re-analysis (stored before) becomes current
    current = "SELECT m.version FROM visits v JOIN measurements m ON m.id = v.current_measurement_id"
    r = wv("reanalyze", "--data", data, "--wound", "1", "--workers", "1", "--summary", tmp_path / "s")
    assert r.returncode == 0, r.stderr
    eng = _engine(data, None)
    with eng.connect() as c:
        assert c.execute(sa.text(current)).scalar() == 1
    actions = [a["action"] for a in _rows(eng, "audit_log")]
    assert actions.count("set_current_version") == 0
    assert actions[-1] == "reanalysis_finished" and "reanalysis_started" in actions
    r = wv("reanalyze", "--data", data, "--wound", "1", "--make-current", "--summary", tmp_path / "s2")
    assert r.returncode == 0, r.stderr
    assert "0 version(s) to measure, 1 already re-analysed" in r.stderr
    with eng.connect() as c:
        assert c.execute(sa.text(current)).scalar() == 2
    assert [a["action"] for a in _rows(eng, "audit_log")].count("set_current_version") == 1  # audited, once


def test_damaged_and_missing_capture_files_fail_with_their_names_and_the_run_goes_on(tmp_path, measured):
    from woundview.records import open_store

    data = tmp_path / "data"
    _fill(data, None, measured, seeds=SEEDS[:3])
    # the selections (dry runs: nothing measured): visits on 2026-11-10, -11, -12 of patients P-000, P-001, P-002
    for sel, n in ((["--since", "2026-11-11"], 2), (["--patient", "P-001"], 1), (["--wound", "3"], 1), (["--all"], 3)):
        r = wv("reanalyze", "--data", data, *sel, "--dry-run")
        assert r.returncode == 0, r.stderr
        assert r.stdout.count("would measure:") == n, (sel, r.stdout)
    r = wv("reanalyze", "--data", data, "--since", "2026-11-31")
    assert r.returncode == 1 and "--since '2026-11-31': expected YYYY-MM-DD" in r.stderr
    r = wv("reanalyze", "--data", data)
    assert r.returncode == 2 and "exactly one of --wound ID, --patient ID, --since DATE, --all" in r.stderr
    with open_store(data) as st:
        f1 = st.capture_files(1)
        f2 = st.capture_files(2)
    damaged = (
        f1["capture/depth/000003.png"][0]
        if "capture/depth/000003.png" in f1
        else next(p for r, (p, _) in sorted(f1.items()) if r.startswith("capture/depth/"))
    )
    missing = next(p for r, (p, _) in sorted(f2.items()) if r.startswith("capture/color/"))
    b = bytearray(damaged.read_bytes())
    b[len(b) // 2] ^= 0xFF
    damaged.write_bytes(bytes(b))
    missing.unlink()
    r = wv("reanalyze", "--data", data, "--all", "--workers", "2", "--summary", tmp_path / "s")
    assert r.returncode == 1
    assert f"{damaged}: damaged (SHA-256 differs from the record" in r.stderr
    assert f"{missing}: missing" in r.stderr
    assert "2 of 3 failed; the others are stored" in r.stderr
    assert "Traceback" not in r.stderr
    new = _reanalysed(_engine(data, None))
    assert [n["capture_id"] for n in new] == [3]
    s = json.loads((tmp_path / "s" / "summary.json").read_text())
    assert sorted(f["capture_id"] for f in s["failures"]) == [1, 2]


# -- a worker that dies mid-capture -------------------------------------------------------------------
def dying_task(job, data_dir, payload=None):
    """The real task, but the worker process dies (os._exit, as a SIGKILL or an out-of-memory kill would end it)
    while measuring WV_TEST_DIE_ALWAYS every time, and WV_TEST_DIE_ONCE the first time only."""
    from woundview.reanalysis.task import run_job

    marks = Path(os.environ["WV_TEST_MARKS"])
    if job.key == os.environ.get("WV_TEST_DIE_ALWAYS"):
        (marks / f"{job.key}-{os.getpid()}").touch()
        os._exit(3)
    if job.key == os.environ.get("WV_TEST_DIE_ONCE") and not (marks / job.key).exists():
        (marks / job.key).touch()
        os._exit(3)
    return run_job(job, data_dir, payload)


def test_a_worker_that_dies_mid_capture_is_retried_once_then_reported(tmp_path, measured, monkeypatch):
    import cloudpickle

    from woundview.reanalysis import Selection, reanalyze
    from woundview.records import open_store

    data = tmp_path / "data"
    _fill(data, None, measured, seeds=SEEDS[:3])
    marks = tmp_path / "marks"
    marks.mkdir()
    monkeypatch.setenv("WV_TEST_MARKS", str(marks))
    monkeypatch.setenv("WV_TEST_DIE_ONCE", "m1")
    monkeypatch.setenv("WV_TEST_DIE_ALWAYS", "m2")
    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers need not import this test module
    try:
        with open_store(data) as st:
            report = reanalyze(st, Selection(all=True), workers=2, task=dying_task)
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    by_key = {o.job.key: o for o in report.outcomes}
    assert by_key["m1"].status == "stored"  # died once, retried, measured
    assert by_key["m3"].status == "stored"
    assert by_key["m2"].status == "failed"
    assert "died 2 times (retried 1x)" in by_key["m2"].message
    assert len([p for p in marks.iterdir() if p.name.startswith("m2-")]) == 2  # two tries, two workers' pids
    assert len(_reanalysed(_engine(data, None))) == 2


def test_edited_masks_are_re_analysed_as_edited_masks(tmp_path, measured):
    """A version measured with given masks (an operator's correction in the app) is run again with those masks,
    on the keyframes they cover, and labelled so; its numbers equal `measure --masks` of the same masks."""
    from woundview.pipeline.options import MeasureOptions
    from woundview.reanalysis import Selection, pipeline_fingerprint, plan_reanalysis, reanalyze
    from woundview.reanalysis.jobs import KIND_EDITED
    from woundview.records import open_store

    seed = _registered(measured)
    cap, mout = measured[seed]
    data = tmp_path / "data"
    _fill(data, None, measured, seeds=(seed,))
    edited = tmp_path / "edited"
    masks = tmp_path / "masks"
    masks.mkdir()
    for p in sorted((mout / "masks").glob("*.png")):  # the automatic version's keyframe masks, one of them cut
        shutil.copy(p, masks / p.name)
    import cv2

    first = sorted(masks.glob("*.png"))[0]
    m = cv2.imread(str(first), cv2.IMREAD_GRAYSCALE)
    ys, xs = (m > 0).nonzero()
    m[:, : int(xs.min() + (xs.max() - xs.min()) * 0.3)] = 0
    cv2.imwrite(str(first), m)
    ids = ",".join(str(int(p.stem)) for p in sorted(masks.glob("*.png")))
    ref = json.loads((mout / "measurements.json").read_text())["reference_frame"]
    order = [ref] + [int(i) for i in ids.split(",") if int(i) != ref]
    r = wv("measure", cap, "--out", edited, "--masks", masks, "--frame-ids", ",".join(map(str, order)))
    assert r.returncode in (0, 1), r.stderr
    with open_store(data) as st:
        st.save_measurement(
            1, edited, visit_id=1, capture_id=1, reason="removed a region on image 1", make_current=True
        )
        plan = plan_reanalysis(st, Selection(all=True), MeasureOptions(), pipeline_fingerprint(MeasureOptions()).id)
        kinds = {j.version: j.kind for j in plan.todo}
        assert kinds[2] == KIND_EDITED and kinds[1] != KIND_EDITED
        report = reanalyze(st, Selection(wound_id=1), workers=1)
        assert len(report.stored) == 2 and not report.failed
        o = next(o for o in report.stored if o.job.version == 2)
        row = st.measurement(o.new_measurement_id)
        assert "with the edited masks of version 2 (removed a region on image 1)" in row["reason"]
        assert row["parameters"]["options"]["frame_ids"] == order  # the keyframes its masks pinned, as run
        assert numbers(row["document"]) == numbers(json.loads((edited / "measurements.json").read_text()))
        assert st.current_measurement(1)["version"] == 2  # the correction stays current

        # side by side: the History tab's table and `export --versions all`
        from woundview.ui.presentation import versions_markdown
        from woundview.ui.records import AppRecords

        vrows = AppRecords(st).version_rows(1)
        # one worker, one job at a time: the re-analyses are stored in the order of the versions they re-run
        assert [(v.version, v.current, v.of_version) for v in vrows] == [
            (1, False, None),
            (2, True, None),
            (3, False, 1),
            (4, False, 2),
        ]
        md = versions_markdown(vrows)
        assert "re-analysis of 1" in md and "re-analysis of 2" in md and "(current)" in md
    r = wv("export", "wound:1", "--format", "csv", "--versions", "all", "--out", tmp_path / "all.csv", "--data", data)
    assert r.returncode == 0, r.stderr
    import csv

    rows = list(csv.DictReader((tmp_path / "all.csv").open()))
    assert [row["version"] for row in rows] == ["1", "2", "3", "4"]
    assert [row["current"] for row in rows] == ["false", "true", "false", "false"]
    assert sorted(row["reanalysis_of_version"] for row in rows) == ["", "", "1", "2"]
    assert len({row["pipeline_fingerprint"] for row in rows if row["pipeline_fingerprint"]}) == 1
    r = wv("export", "wound:1", "--format", "csv", "--out", tmp_path / "cur.csv", "--data", data)
    assert [row["version"] for row in csv.DictReader((tmp_path / "cur.csv").open())] == ["2"]
    r = wv("export", "wound:1", "--format", "fhir", "--versions", "all", "--out", tmp_path / "x.json", "--data", data)
    assert r.returncode == 1 and "--versions all: a fhir export shows one version per visit" in r.stderr


def test_store_add_creates_refuses_and_does_not_store_a_sweep_twice(tmp_path, measured):
    cap, mout = measured[_registered(measured)]
    data = tmp_path / "data"
    r = wv("store", "add", cap, "--patient", "P-9", "--wound", "W1", "--data", data, "--existing-only")
    assert r.returncode == 1 and "no records store there" in r.stderr
    r = wv("store", "add", cap, "--patient", "P-9", "--wound", "W1", "--data", data, "--visit-date", "2026-13-01")
    assert r.returncode == 1 and "--visit-date '2026-13-01': expected YYYY-MM-DD" in r.stderr
    r = wv("store", "add", cap, "--patient", "P-9", "--wound", "W1", "--data", data, "--from-measure", mout)
    assert r.returncode == 0, r.stderr
    assert "created patient: P-9" in r.stderr and "created wound: W1" in r.stderr
    r = wv("store", "add", cap, "--patient", "P-9", "--wound", "W1", "--data", data, "--from-measure", mout)
    assert r.returncode == 0 and "already stored" in r.stderr
    r = wv(
        "store",
        "add",
        cap,
        "--patient",
        "P-10",
        "--wound",
        "W1",
        "--data",
        data,
        "--existing-only",
        "--from-measure",
        mout,
    )
    assert r.returncode == 1 and "patient 'P-10': not in the store (--existing-only" in r.stderr
    r = wv(
        "store",
        "add",
        cap,
        "--patient",
        "P-9",
        "--wound",
        "W7",
        "--data",
        data,
        "--existing-only",
        "--from-measure",
        mout,
    )
    assert r.returncode == 1 and "wound 'W7' of patient 'P-9': not in the store" in r.stderr
    r = wv("store", "add", tmp_path / "nothing", "--patient", "P-9", "--wound", "W1", "--data", data)
    assert r.returncode == 1 and "nothing: no such capture folder or recording" in r.stderr
    # reanalyze on a store that cannot be opened: said, with the path, exit 1
    r = wv("reanalyze", "--data", tmp_path / "nowhere", "--all")
    assert r.returncode == 1 and "nowhere/woundview.sqlite: no records store there" in r.stderr
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "woundview.sqlite").write_bytes(b"this is not a database" * 100)
    r = wv("reanalyze", "--data", bad, "--all")
    assert r.returncode == 1 and "cannot open the database" in r.stderr and "Traceback" not in r.stderr
    eng = _engine(data, None)
    assert len(_rows(eng, "measurements")) == 1
    actions = [a["action"] for a in _rows(eng, "audit_log")]
    assert actions[:4] == ["create_patient", "add_wound", "add_visit", "save_measurement"]


def test_store_add_measures_as_measure_does(tmp_path, measured):
    """Without --from-measure the capture is measured: the stored numbers are `woundview measure`'s."""
    from woundview.records import open_store

    cap, mout = measured[SEEDS[1]]
    data = tmp_path / "data"
    r = wv("store", "add", cap, "--patient", "P-1", "--wound", "W1", "--data", data)
    assert r.returncode == 0, r.stderr
    with open_store(data) as st:
        row = st.measurement(1)
        files = st.measurement_files(1)
    assert numbers(row["document"]) == numbers(json.loads((mout / "measurements.json").read_text()))
    assert row["parameters"]["options"]["mesher"] == "bspline"
    assert any(r.startswith("keyframes/") and r.endswith(".jpg") for r in files)
    assert any(r.startswith("capture/color/") for r in files)


def test_help_and_measure_do_not_import_dask(tmp_path, measured):
    cap, _ = measured[SEEDS[0]]
    probe = (
        "import sys\nfrom woundview.cli import main\n"
        "for args in (['--help'], ['reanalyze', '--help'], ['measure', sys.argv[1], '--out', sys.argv[2]]):\n"
        "    try:\n        main(args, standalone_mode=False)\n    except SystemExit:\n        pass\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", probe, str(cap), str(tmp_path / "o")],
        capture_output=True,
        text=True,
        env=_env(),
        cwd=ROOT,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]"
