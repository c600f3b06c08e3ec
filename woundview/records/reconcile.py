"""The file store against the database: reconciling them (at every opening) and moving the folders of stores
made before issue 13 (named by a patient's pseudonym) to folders named by row id.

:class:`ReconcileMixin` is one part of :class:`woundview.records.store.Store`; it relies on these members of
the store: ``_read()``, ``_write()``, ``_audit()``, ``_backup()``, ``schema_version()``, ``data_dir``,
``files``, ``dialect``.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field

import sqlalchemy as sa

from ..errors import InputError
from . import models as m
from .base import patient_folder
from .files import FileCheck

log = logging.getLogger(__name__)


@dataclass
class ReconcileReport:
    quick_check: str
    files: FileCheck
    removed_orphans: list[str] = field(default_factory=list)
    finished_erasures: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.quick_check == "ok" and self.files.ok

    def summary(self) -> str:
        f = self.files
        parts = [
            f"database check: {self.quick_check}",
            f"{len(f.missing)} missing file(s)",
            f"{len(f.damaged)} damaged file(s)",
            f"{len(f.removed_tmp)} stray temporary file(s) removed",
            f"{len(self.removed_orphans)} orphan file(s) of interrupted saves removed",
            f"{len(f.orphans)} orphan file(s) kept",
        ]
        return "; ".join(parts)


class ReconcileMixin:
    """Reconciling files and rows; moving identifier-named folders."""

    def migrate_identifier_folders(self) -> list[str]:
        """Rename file store folders named by a patient's pseudonym (stores before issue 13) to
        :func:`patient_folder`, after a backup of the database; → the patient ids moved.

        Per patient: the folder is renamed, then its rows are updated in one transaction.  A crash between
        the two leaves the old folder gone and the new one there; the next start sees that and updates the
        rows only, so the files are never orphaned (nor removed as orphans)."""
        with self._read() as conn:
            rows = conn.execute(
                sa.select(m.patients.c.id, m.patients.c.pseudonym, m.captures.c.folder)
                .join(m.wounds, m.wounds.c.patient_id == m.patients.c.id)
                .join(m.visits, m.visits.c.wound_id == m.wounds.c.id)
                .join(m.captures, m.captures.c.visit_id == m.visits.c.id)
            ).all()
        legacy = sorted({(int(pid), ps) for pid, ps, folder in rows if folder.split("/", 1)[0] == ps})
        legacy += [(pid, ps) for pid, ps in self._legacy_only_on_disk() if (pid, ps) not in legacy]
        if not legacy:
            return []
        backup = self._backup(self.schema_version()) if self.dialect == "sqlite" else None
        log.warning(
            "records store: moving %d patient folder(s) named by an identifier to folders named by row "
            "id (database backed up first%s)",
            len(legacy),
            f" to {backup}" if backup else "",
        )
        moved = []
        for pid, pseudonym in legacy:
            new = patient_folder(pid)
            old_p, new_p = self.files.root / pseudonym, self.files.root / new
            if old_p.is_dir() and not new_p.exists():
                os.replace(old_p, new_p)
                from .files import fsync_dir

                fsync_dir(self.files.root)
            elif old_p.is_dir():  # both: a move cut short after files were added anew; merge file by file
                for f in sorted(old_p.rglob("*")):
                    if f.is_file():
                        dest = new_p / f.relative_to(old_p)
                        dest.parent.mkdir(parents=True, exist_ok=True)
                        os.replace(f, dest)
                self.files.remove_tree(pseudonym)
            prefix, n = pseudonym + "/", len(pseudonym) + 1
            with self._write() as conn:
                caps = conn.execute(
                    sa.select(m.captures.c.id, m.captures.c.folder).where(m.captures.c.folder.like(prefix + "%"))
                ).all()
                for cid, folder in caps:
                    if not folder.startswith(prefix):
                        continue
                    conn.execute(
                        m.captures.update().where(m.captures.c.id == cid).values(folder=new + "/" + folder[n:])
                    )
                    for fid, rel in conn.execute(
                        sa.select(m.capture_files.c.id, m.capture_files.c.relpath).where(
                            m.capture_files.c.capture_id == cid
                        )
                    ).all():
                        if rel.startswith(prefix):
                            conn.execute(
                                m.capture_files.update()
                                .where(m.capture_files.c.id == fid)
                                .values(relpath=new + "/" + rel[n:])
                            )
                self._audit(conn, "migrate_patient_folder", None, patient_id=pid, captures=len(caps))
            moved.append(str(pid))
        return moved

    def _legacy_only_on_disk(self) -> list[tuple[int, str]]:
        """Patients whose pseudonym-named folder exists though no row points into it (a move cut short)."""
        if not self.files.root.is_dir():
            return []
        names = {p.name for p in self.files.root.iterdir() if p.is_dir() and not p.name.startswith("+")}
        if not names:
            return []
        with self._read() as conn:
            return [
                (int(r[0]), r[1])
                for r in conn.execute(
                    sa.select(m.patients.c.id, m.patients.c.pseudonym).where(m.patients.c.pseudonym.in_(names))
                ).all()
            ]

    # -- reconcile ------------------------------------------------------------------------------
    def reconcile(self, *, verify: str = "full", stale_age_s: float = 300.0) -> ReconcileReport:
        """Compare file rows with the file store: remove stale temporaries and orphans, report the rest."""
        with self._read() as conn:
            expected = dict(conn.execute(sa.select(m.capture_files.c.relpath, m.capture_files.c.sha256)).all())
            captured = {r[0] for r in conn.execute(sa.select(m.captures.c.folder)).all()}
            patients = conn.execute(sa.select(m.patients.c.id, m.patients.c.pseudonym)).all()
        # a patient's folder by row id, or (a store not yet migrated) by pseudonym
        pseudonyms = {r[1] for r in patients} | {patient_folder(r[0]) for r in patients}
        if verify not in ("full", "exists"):
            raise InputError(f"verify {verify!r}: expected 'full' or 'exists'")
        check = self.files.scan(expected, stale_tmp_age_s=stale_age_s, verify_hashes=(verify == "full"))
        report = ReconcileReport("ok", check)
        import shutil
        import time

        now = time.time()
        version_folders = {"/".join(r.split("/")[:3]) for r in expected if r.count("/") >= 3}
        kept = []
        for rel in check.orphans:
            top = rel.split("/", 1)[0]
            capture_folder = "/".join(rel.split("/", 2)[:2])
            p = self.files.root / rel
            try:
                age = now - p.stat().st_mtime
            except FileNotFoundError:
                continue
            if top not in pseudonyms:
                # the rows are gone (a patient deletion whose file removal was cut short): finish it
                self.files.remove_tree(top)
                if top not in report.finished_erasures:
                    report.finished_erasures.append(top)
            elif capture_folder not in captured and age >= stale_age_s:
                p.unlink()
                report.removed_orphans.append(rel)
            elif rel.count("/") >= 3 and "/".join(rel.split("/")[:3]) not in version_folders and age >= stale_age_s:
                # a version added to a stored capture (a re-analysis, a later app save) that never committed:
                # its folder holds no recorded file
                p.unlink()
                report.removed_orphans.append(rel)
            else:
                kept.append(rel)
        check.orphans = kept
        for tmp in sorted(self.data_dir.glob("woundview-*-*")):
            # the working folders of saves, adds and re-analyses cut short (their process was killed)
            try:
                if (
                    tmp.is_dir()
                    and tmp.name.split("-")[1] in ("save", "add", "reanalysis")
                    and now - tmp.stat().st_mtime >= stale_age_s
                ):
                    shutil.rmtree(tmp, ignore_errors=True)
            except OSError:
                pass
        for rel in check.missing:
            log.error("capture file missing: %s", rel)
        for rel in check.damaged:
            log.error("capture file damaged (SHA-256 differs from the record): %s", rel)
        return report
