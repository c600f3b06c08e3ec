"""The file store beside the database: capture files written so a crash never leaves half a file.

Order of a save (``../shared/docs/security.md``, "Storing without loss"): each
file is written to ``name.tmp`` in its final folder, flushed, ``fsync``-ed,
renamed over ``name`` with ``os.replace`` and the folder ``fsync``-ed; only
then does the database row holding the file's SHA-256 get committed.  A crash
therefore leaves at worst a stray ``*.tmp`` or a complete file no row points
to (an orphan); never a row whose file is missing or half written.

Layout under the data folder::

    files/+p<patient row id>/<capture token>/<role><suffix>

The patient folder makes deleting a patient's data one ``rmtree``; it is named
by the patient's row id, never by an identifier (``+`` cannot begin a
pseudonym, so the two never collide; stores made before issue 13 named it by
the pseudonym and are migrated when they open).  The capture token is random
so that two stations sharing a network folder never write into the same
folder.  Folders and files are made private (or group-only, see
:mod:`woundview.records.perms`) as they are created, whatever the umask.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..io import atomic_write, fsync_dir
from . import perms

log = logging.getLogger(__name__)

FILES_DIR = "files"
_CHUNK = 1 << 20


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def _mkdirs_durable(path: Path) -> None:
    """Create ``path`` and its missing parents, fsync-ing each parent so the new entries survive power loss."""
    missing = []
    p = path
    while not p.exists():
        missing.append(p)
        p = p.parent
    for d in reversed(missing):
        d.mkdir(mode=perms.dir_mode() & 0o777, exist_ok=True)
        perms.apply_to_new(d, is_dir=True)
        fsync_dir(d.parent)


def _open_new(path: Path):
    """``open(path, "wb")`` with the store's file mode from the start (never world-readable, whatever the umask)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, perms.file_mode())
    if os.name == "posix":
        os.fchmod(fd, perms.file_mode())
    fh = os.fdopen(fd, "wb")
    perms.apply_to_new(path, is_dir=False)
    return fh


def copy_durable(src: Path, dest: Path) -> tuple[str, int]:
    """Copy ``src`` to ``dest`` (tmp → fsync → replace → fsync folder); return (sha256, size) of what was written."""
    _mkdirs_durable(dest.parent)
    h = hashlib.sha256()
    size = 0

    def copy(fout) -> None:
        nonlocal size
        with open(src, "rb") as fin:
            while chunk := fin.read(_CHUNK):
                h.update(chunk)
                size += len(chunk)
                fout.write(chunk)

    atomic_write(dest, copy, open_new=_open_new)
    return h.hexdigest(), size


def write_durable(dest: Path, data: bytes) -> tuple[str, int]:
    """Write ``data`` to ``dest`` the same way as :func:`copy_durable`."""
    _mkdirs_durable(dest.parent)
    atomic_write(dest, lambda fh: fh.write(data), open_new=_open_new)
    return hashlib.sha256(data).hexdigest(), len(data)


@dataclass
class FileCheck:
    """What :meth:`FileStore.scan` found: rows without a good file, files without a row."""

    missing: list[str] = field(default_factory=list)  # relpaths with a row but no file
    damaged: list[str] = field(default_factory=list)  # relpaths whose SHA-256 differs from the row
    orphans: list[str] = field(default_factory=list)  # files no row points to (a save cut short)
    removed_tmp: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not (self.missing or self.damaged)


class FileStore:
    """Capture files under ``<data dir>/files``, addressed by paths relative to that folder."""

    def __init__(self, data_dir: Path) -> None:
        self.root = Path(data_dir) / FILES_DIR
        _mkdirs_durable(self.root)

    def path(self, relpath: str) -> Path:
        p = (self.root / relpath).resolve()
        if self.root.resolve() not in p.parents:
            raise ValueError(f"file store path {relpath!r} leaves the file store")
        return p

    def put(self, src: Path, relpath: str) -> tuple[str, int]:
        return copy_durable(Path(src), self.path(relpath))

    def put_bytes(self, data: bytes, relpath: str) -> tuple[str, int]:
        return write_durable(self.path(relpath), data)

    def remove_tree(self, rel_folder: str) -> None:
        p = self.path(rel_folder)
        if p.exists():
            shutil.rmtree(p)
            fsync_dir(p.parent)

    def scan(self, expected: dict[str, str], *, stale_tmp_age_s: float = 0.0, verify_hashes: bool = True) -> FileCheck:
        """Compare the files on disk with ``expected`` (relpath → sha256).

        Stray ``*.tmp`` files older than ``stale_tmp_age_s`` are deleted (with
        several stations on one shared folder a young ``.tmp`` may be another
        station's save in progress).
        """
        check = FileCheck()
        now = time.time()
        on_disk: set[str] = set()
        for dirpath, _dirs, names in os.walk(self.root):
            for name in names:
                full = Path(dirpath) / name
                rel = full.relative_to(self.root).as_posix()
                if name.endswith(".tmp"):
                    try:
                        if now - full.stat().st_mtime >= stale_tmp_age_s:
                            full.unlink()
                            check.removed_tmp.append(rel)
                    except FileNotFoundError:
                        pass
                    continue
                on_disk.add(rel)
        for rel, digest in expected.items():
            if rel not in on_disk:
                check.missing.append(rel)
            elif verify_hashes and sha256_file(self.root / rel) != digest:
                check.damaged.append(rel)
        check.orphans = sorted(on_disk - set(expected))
        if check.removed_tmp:
            log.warning("removed %d stray temporary file(s) of interrupted saves", len(check.removed_tmp))
        return check
