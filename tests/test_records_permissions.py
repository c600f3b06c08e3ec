"""The records store and the computer's other users (issue 13, line 3): private whatever the umask, fixed and
said on start, refused only when it cannot be fixed, one named group for a shared folder, and no identifier in
any folder name (stores made before are migrated, after a backup, and stay readable)."""

from __future__ import annotations

import grp
import logging
import os
import shutil
import sqlite3
import stat
import subprocess
import tempfile
from pathlib import Path

import pytest
from _ui_standins import PATIENT, WOUND, saved_visit

from woundview.records import open_store
from woundview.records.store import DB_NAME, StoreError, patient_folder

pytestmark = pytest.mark.skipif(os.name != "posix", reason="POSIX permissions")
ROOT = os.name == "posix" and os.geteuid() == 0
NOBODY = 65534


@pytest.fixture(scope="module")
def template():
    """A store with one saved visit, made under umask 022 in a folder others can traverse (as /srv would be)."""
    old = os.umask(0o022)
    base = Path(tempfile.mkdtemp(prefix="woundview-perm-"))
    try:
        os.chmod(base, 0o755)
        saved_visit(base / "data")
        yield base / "data"
    finally:
        os.umask(old)
        shutil.rmtree(base, ignore_errors=True)


@pytest.fixture
def data(template):
    dest = template.parent / f"copy-{os.urandom(4).hex()}"
    shutil.copytree(template, dest)
    yield dest
    shutil.rmtree(dest, ignore_errors=True)


def modes(root: Path) -> dict[str, int]:
    out = {".": stat.S_IMODE(os.stat(root).st_mode)}
    for p in root.rglob("*"):
        if not p.is_socket():
            out[p.relative_to(root).as_posix()] = stat.S_IMODE(os.lstat(p).st_mode)
    return out


def test_a_store_is_private_whatever_the_umask(template):
    m = modes(template)
    dirs = {k: v for k, v in m.items() if (k == "." or (template / k).is_dir()) and not k.startswith("work/")}
    # the store's files; the app's work files (a capture being measured) lie in a private folder
    files = {k: v for k, v in m.items() if k not in dirs and not k.startswith("work/")}
    assert "work" in dirs and files and all(v & 0o077 == 0 for v in dirs.values()), {
        k: oct(v) for k, v in dirs.items() if v & 0o077
    }
    assert all(v & 0o077 == 0 for v in files.values()), {k: oct(v) for k, v in files.items() if v & 0o077}
    assert DB_NAME in files and any(k.endswith(".jpg") for k in files)
    # no identifier in any folder or file name
    assert not [k for k in m if PATIENT in k or WOUND in k]
    assert sorted(p.name for p in (template / "files").iterdir()) == [patient_folder(1)]


@pytest.mark.skipif(not ROOT, reason="needs root to act as user nobody")
def test_another_user_reads_nothing(template):
    targets = [template / DB_NAME] + sorted(p for p in (template / "files").rglob("*.jpg"))[:1]
    assert os.access(template.parent, os.R_OK | os.X_OK) and stat.S_IMODE(os.stat(template.parent).st_mode) == 0o755
    for p in targets:
        r = subprocess.run(
            ["cat", str(p)],
            capture_output=True,
            timeout=10,
            preexec_fn=lambda: (os.setgroups([]), os.setgid(NOBODY), os.setuid(NOBODY)),
        )
        assert r.returncode != 0 and b"Permission denied" in r.stderr, (p, r.stderr[-200:])


def test_an_open_store_is_fixed_on_start_and_says_so(data, caplog):
    for p in [data, *data.rglob("*")]:
        os.chmod(p, 0o755 if p.is_dir() else 0o644)
    with caplog.at_level(logging.WARNING, logger="woundview.records.perms"):
        with open_store(data, verify="full") as s:
            assert len(s.permissions.fixed) >= 5 and s.last_reconcile.ok
    assert "readable by other users" in caplog.text
    assert all(v & 0o077 == 0 for v in modes(data).values())


@pytest.mark.skipif(not ROOT, reason="needs root to give a file to another user")
def test_what_cannot_be_fixed_is_refused(data):
    jpg = next(data.rglob("*.jpg"))
    os.chown(jpg, NOBODY, NOBODY)
    os.chmod(jpg, 0o644)
    with pytest.raises(StoreError, match=r"other users may read.*chmod -R go-rwx"):
        open_store(data)
    os.chmod(jpg, 0o600)  # another user's, but private: nothing to refuse
    open_store(data).close()


def test_a_shared_group_reads_and_nobody_else(data):
    group = grp.getgrgid(os.getgid()).gr_name
    with open_store(data, shared_group=group) as s:
        assert s.permissions.group == group
    for again in (None, group):  # a later start without the option keeps it shared
        open_store(data, shared_group=again).close()
        m = modes(data)
        for k, v in m.items():
            p = data / k if k != "." else data
            assert v & 0o007 == 0 and os.stat(p).st_gid == os.getgid(), (k, oct(v))
            assert v == (0o2750 if p.is_dir() else 0o640), (k, oct(v))
    with pytest.raises(StoreError, match="no such group"):
        open_store(data, shared_group="no-such-group-here")


def _make_legacy(data: Path) -> None:
    """The layout of stores before issue 13: the patient's folder named by its pseudonym."""
    new = patient_folder(1)
    (data / "files" / new).rename(data / "files" / PATIENT)
    db = sqlite3.connect(data / DB_NAME)
    with db:
        db.execute("UPDATE captures SET folder = replace(folder, ?, ?)", (new + "/", PATIENT + "/"))
        db.execute("UPDATE capture_files SET relpath = replace(relpath, ?, ?)", (new + "/", PATIENT + "/"))
    db.close()


@pytest.mark.parametrize("cut_short", [False, True])
def test_identifier_named_folders_are_migrated_after_a_backup(data, cut_short):
    _make_legacy(data)
    if cut_short:  # a move cut short: the folder renamed, the rows not yet
        (data / "files" / PATIENT).rename(data / "files" / patient_folder(1))
    backups = set((data / "backups").glob("*.sqlite")) if (data / "backups").exists() else set()
    with open_store(data, verify="full") as s:
        assert s.last_reconcile.ok and not s.last_reconcile.files.orphans, s.last_reconcile.summary()
        assert [p.name for p in (data / "files").iterdir()] == [patient_folder(1)]
        from woundview.records.files import sha256_file

        (visit,) = [v["id"] for v in s.visits_of(1)]
        files = s.capture_files(s.latest_measurement(visit)["capture_id"])
        assert files and all(p.is_file() and sha256_file(p) == d for p, d in files.values())  # still opens
        assert all(patient_folder(1) in str(p) for p, _ in files.values())
        assert len(s.audit_entries(action="migrate_patient_folder")) == 1
    assert len(set((data / "backups").glob("*.sqlite")) - backups) == 1
    with open_store(data, verify="full") as s:  # once only
        assert len(s.audit_entries(action="migrate_patient_folder")) == 1


def test_a_deidentified_export_name_carries_no_identifier(data):
    from woundview.records import Actor
    from woundview.ui.records import AppRecords

    r = AppRecords.open(data)
    try:
        name, content = r.export(1, "csv", Actor("nurse1", "admin", "t"), deidentify=True)
        assert PATIENT not in name and WOUND not in name and PATIENT.encode() not in content
        plain, _ = r.export(1, "csv", Actor("nurse1", "admin", "t"))
        assert plain.startswith(f"{PATIENT}_{WOUND}_")  # the named export keeps its name
    finally:
        r.close()
