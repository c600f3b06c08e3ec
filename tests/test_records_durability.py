"""A process killed with SIGKILL during a save leaves a store that reopens consistent.

The child saves measurements in a loop; it is killed either at a chosen
moment inside the save (the k-th fsync, rename or audit insert, by wrapping
those calls in the child) or after a random delay.  After each kill the store
must reopen, pass SQLite's integrity check, hold no half-written file and no
temporary, and every visible measurement must have all its files with the
recorded SHA-256 — and nothing that was reported saved may be lost.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import time

import pytest
import sqlalchemy as sa

from woundview.records import models, open_store
from woundview.records.example import write_example_measure_folder
from woundview.records.files import sha256_file

CHILD = textwrap.dedent("""
    import os, signal, sys
    from woundview.records import open_store
    from woundview.records.store import Store
    data, src, wid, mode = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
    store = open_store(data, stale_age_s=1e9)
    if mode != "timed":
        where, k = mode.split("#")
        k = int(k)
        n = [0]
        def wrap(orig):
            def f(*a, **kw):
                n[0] += 1
                if n[0] == k:
                    os.kill(os.getpid(), signal.SIGKILL)
                return orig(*a, **kw)
            return f
        if where == "audit":
            Store._audit = wrap(Store._audit)
        else:
            setattr(os, where, wrap(getattr(os, where)))
    print("ready", flush=True)
    i = 0
    while True:
        store.save_measurement(wid, src)
        i += 1
        print("saved", i, flush=True)
""")

# (what to interrupt, on which call): first file's fsync (tmp written, not renamed), a rename in the middle
# of the files, the folder fsync after a rename, the audit insert of the first and of the second save
# (inside the open transaction, just before the commit)
N_FILES = 0
MOMENTS = ["fsync#1", "replace#4", "fsync#9", "audit#2", "audit#5"]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("durable")
    src = write_example_measure_folder(root / "measure", n=25)
    global N_FILES
    from woundview.records.measure_folder import read_measure_folder

    N_FILES = len(read_measure_folder(src).files)
    assert N_FILES == 8
    return root, src


def _check_consistent(data, saved_reported: int, before: int) -> int:
    store = open_store(data, stale_age_s=0)
    try:
        r = store.last_reconcile
        assert r.ok, r.summary()
        assert not list(data.rglob("*.tmp"))
        assert r.files.orphans == []
        with store.engine.connect() as c:
            assert c.exec_driver_sql("PRAGMA integrity_check").scalar() == "ok"
            assert c.exec_driver_sql("PRAGMA foreign_key_check").fetchall() == []
            n_meas = c.execute(sa.select(sa.func.count()).select_from(models.measurements)).scalar()
            n_visits = c.execute(sa.select(sa.func.count()).select_from(models.visits)).scalar()
            n_caps = c.execute(sa.select(sa.func.count()).select_from(models.captures)).scalar()
            n_saves = c.execute(
                sa.select(sa.func.count())
                .select_from(models.audit_log)
                .where(models.audit_log.c.action == "save_measurement")
            ).scalar()
            caps = c.execute(sa.select(models.captures.c.id, models.captures.c.folder)).all()
        # one save = one visit + one capture + one version + one audit row, all or nothing
        assert n_meas == n_visits == n_caps == n_saves
        assert before + saved_reported <= n_meas <= before + saved_reported + 1
        for cid, folder in caps:
            files = store.capture_files(cid)
            assert len(files) == N_FILES and all(sha256_file(p) == h for p, h in files.values())
            assert {
                p.parent.relative_to(store.files.root).as_posix().split("/masks")[0] for p, _ in files.values()
            } == {folder}
        return n_meas
    finally:
        store.close()


def _run_child(data, src, wid, mode, delay=None):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(data), str(src), str(wid), mode],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    if delay is not None:
        assert p.stdout.readline().strip() == "ready"
        time.sleep(delay)
        p.send_signal(signal.SIGKILL)
    try:
        out, err = p.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        p.kill()
        raise
    assert p.returncode == -signal.SIGKILL, err[-2000:]
    return sum(1 for line in out.splitlines() if line.startswith("saved"))


def test_kill_at_chosen_moments_of_a_save(setup):
    root, src = setup
    data = root / "data-moments"
    with open_store(data) as s:
        wid = s.add_wound(s.create_patient(), "left heel")
    total = 0
    for mode in MOMENTS:
        saved = _run_child(data, src, wid, mode)
        total = _check_consistent(data, saved, total)
    assert total >= 1  # the later moments let earlier saves finish


def test_kill_at_random_moments(setup):
    root, src = setup
    data = root / "data-random"
    with open_store(data) as s:
        wid = s.add_wound(s.create_patient(), "left heel")
    rng = random.Random(7)
    total = 0
    for _ in range(4):
        saved = _run_child(data, src, wid, "timed", delay=rng.uniform(0.0, 0.4))
        total = _check_consistent(data, saved, total)
