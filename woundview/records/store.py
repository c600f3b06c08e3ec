"""The durable store: patients, wounds, visits, captures, measurement versions, observations, audit.

SQLite by default (one file in the data folder), PostgreSQL for several
stations (``database_url``).  Capture files live in the data folder's file
store (:mod:`woundview.records.files`) and are written, fsync-ed and renamed
into place *before* the transaction that records them commits, so a crash at
any moment leaves either the whole save or nothing visible.

SQLite settings (``../shared/docs/security.md``): WAL with ``synchronous=FULL``
(with NORMAL a committed transaction can roll back after a power cut),
``foreign_keys=ON``, a busy timeout, ``secure_delete=ON`` (deleted rows are
overwritten, so an erased patient is not left in free pages), one writer at a
time (writes take the lock up front with ``BEGIN IMMEDIATE``), and
``PRAGMA quick_check`` when the store opens.
"""

from __future__ import annotations

import json
import logging
import os
import re
import secrets
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy import event

from ..errors import InputError, StoreError
from ..types import MEASUREMENT_KEYS, QUALITY_STATUSES
from . import accounts
from . import models as m
from .files import FileCheck, FileStore
from .history import HistoryPoint, WoundHistory, compute_history
from .identifiers import check_identifier
from .measure_folder import manifest_sha256, read_measure_folder, validate_measurements
from .migrations import backup_postgresql, backup_sqlite, get_version, migrate

log = logging.getLogger(__name__)

DB_NAME = "woundview.sqlite"
BACKUP_DIR = "backups"
CLOCK_REFERENCES = ("head", "heel")
EXUDATE_AMOUNTS = ("none", "scant", "small", "moderate", "large")
EXUDATE_TYPES = ("serous", "serosanguineous", "sanguineous", "purulent", "seropurulent")
TISSUE_TYPES = ("epithelial", "granulation", "slough", "necrotic", "eschar", "hypergranulation", "other")


@dataclass(frozen=True)
class Actor:
    """Who does something, for the audit log: the operator's user name, role and where from."""

    username: str = "system"
    role: str = "system"
    origin: str = "local"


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


@dataclass(frozen=True)
class NewVersion:
    """One version to save: a ``woundview measure`` output folder, why it exists (the app's label), more files."""

    folder: Path
    reason: str = "measured"
    extra_files: dict[str, Path] | None = None
    parameters: dict | None = None
    algorithm_version: str | None = None  # None: the document's own (``versions.woundview``)


@dataclass(frozen=True)
class Saved:
    visit_id: int
    capture_id: int | None
    measurement_id: int
    version: int


@dataclass(frozen=True)
class LoginPolicy:
    """Sign-in limits per account, whatever the connection (issue 13; a 4-digit PIN has 10,000 values).

    After ``backoff_after`` failures each further attempt waits ``base_delay_s`` × 2^(n − backoff_after)
    (at most ``window_s``) after the last one; at most ``max_in_window`` failures are answered in any
    ``window_s``; ``lock_after`` failures lock the account until ``woundview users unlock NAME``."""

    backoff_after: int = 5
    base_delay_s: float = 15.0
    window_s: float = 15 * 60.0
    max_in_window: int = 10
    lock_after: int = 30

    def state(self, failures_newest_first: list[datetime], now: datetime) -> LoginState:
        n = len(failures_newest_first)
        if n >= self.lock_after:
            return LoginState(n, True, 0.0)
        wait = 0.0
        if n >= self.backoff_after:
            delay = min(self.window_s, self.base_delay_s * 2 ** (n - self.backoff_after))
            wait = max(wait, delay - (now - failures_newest_first[0]).total_seconds())
        in_window = [t for t in failures_newest_first if (now - t).total_seconds() < self.window_s]
        if len(in_window) >= self.max_in_window:
            oldest = in_window[self.max_in_window - 1]
            wait = max(wait, self.window_s - (now - oldest).total_seconds())
        return LoginState(n, False, max(0.0, wait))


@dataclass(frozen=True)
class LoginState:
    failures: int  # since the last success or unlock
    locked: bool
    wait_s: float  # 0: the next attempt is answered


@dataclass(frozen=True)
class SignInResult:
    actor: Actor | None
    state: LoginState


LOGIN_POLICY = LoginPolicy()
_ACCOUNT_LOCKS: dict[str, Any] = {}
_ACCOUNT_LOCKS_GUARD = threading.Lock()
_DUMMY_HASH: list[str] = []


def _account_lock(username: str):
    with _ACCOUNT_LOCKS_GUARD:
        if len(_ACCOUNT_LOCKS) > 10_000:  # names an attacker made up: forget the idle ones
            for k in [k for k, v in _ACCOUNT_LOCKS.items() if not v.locked()]:
                del _ACCOUNT_LOCKS[k]
        return _ACCOUNT_LOCKS.setdefault(username, threading.Lock())


def _dummy_hash() -> str:
    """A hash of a random secret, checked for names that are not accounts (so they take as long)."""
    with _ACCOUNT_LOCKS_GUARD:
        if not _DUMMY_HASH:
            _DUMMY_HASH.append(accounts.hash_secret(secrets.token_urlsafe(16)))
        return _DUMMY_HASH[0]


def default_data_dir() -> Path:
    """``$WOUNDVIEW_DATA``, else the platform's per-user data folder."""
    env = os.environ.get("WOUNDVIEW_DATA")
    if env:
        return Path(env)
    if sys.platform == "win32":
        return Path(os.environ.get("LOCALAPPDATA", Path.home() / "AppData" / "Local")) / "woundview"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Application Support" / "woundview"
    return Path(os.environ.get("XDG_DATA_HOME", Path.home() / ".local" / "share")) / "woundview"


def _utcnow() -> datetime:
    return datetime.now(timezone.utc).replace(tzinfo=None)


def to_utc_naive(t: datetime | str | None) -> datetime | None:
    """Aware datetimes are converted to UTC; naive ones are taken as UTC; ISO strings are parsed."""
    if t is None:
        return None
    if isinstance(t, str):
        try:
            t = datetime.fromisoformat(t.replace("Z", "+00:00"))
        except ValueError as exc:
            raise InputError(f"time {t!r}: expected an ISO 8601 date-time") from exc
    if t.tzinfo is not None:
        t = t.astimezone(timezone.utc).replace(tzinfo=None)
    return t


def as_utc(t: datetime | None) -> datetime | None:
    return None if t is None else t.replace(tzinfo=timezone.utc)


def _make_engine(data_dir: Path, database_url: str | None) -> sa.Engine:
    if database_url is None:
        engine = sa.create_engine(f"sqlite:///{data_dir / DB_NAME}")

        @event.listens_for(engine, "connect")
        def _on_connect(dbapi_conn, _record):
            # take transaction control from the sqlite3 module, so DDL is transactional too
            dbapi_conn.isolation_level = None
            cur = dbapi_conn.cursor()
            mode = cur.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            if mode.lower() != "wal":
                log.warning(
                    "SQLite refused WAL mode (got %s): is the data folder on a network share? "
                    "Use PostgreSQL for several stations.",
                    mode,
                )
            cur.execute("PRAGMA synchronous=FULL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA busy_timeout=10000")
            cur.execute("PRAGMA secure_delete=ON")
            cur.close()

        @event.listens_for(engine, "begin")
        def _on_begin(conn):
            write = conn.get_execution_options().get("woundview_write", False)
            conn.exec_driver_sql("BEGIN IMMEDIATE" if write else "BEGIN")

        return engine
    url = sa.make_url(database_url)
    if url.get_backend_name() != "postgresql":
        raise StoreError(
            f"database URL {url.render_as_string()}: only postgresql:// URLs are supported "
            f"(or none, for the SQLite file in the data folder)"
        )
    if url.drivername == "postgresql":
        url = url.set(drivername="postgresql+psycopg")
    try:
        return sa.create_engine(url, pool_pre_ping=True)
    except ModuleNotFoundError as exc:
        raise StoreError("PostgreSQL needs the psycopg package (pip install 'psycopg[binary]')") from exc


def patient_folder(patient_id: int) -> str:
    """The file store folder of a patient: named by its row id, never by an identifier (issue 13)."""
    return f"+p{int(patient_id)}"


def open_store(
    data_dir: str | Path | None = None,
    database_url: str | None = None,
    *,
    actor: Actor | None = None,
    verify: str = "full",
    stale_age_s: float = 300.0,
    shared_group: str | None = None,
) -> Store:
    """Open (creating or migrating as needed) the store in ``data_dir`` and reconcile files and rows.

    ``verify``: ``"full"`` re-hashes every capture file, ``"exists"`` checks only
    that each is there (faster on a large store; exports re-check the files they use).  Stray ``*.tmp`` files and orphans of interrupted saves
    older than ``stale_age_s`` are removed (younger ones may be another
    station's save in progress).  The reconcile report is on ``store.last_reconcile``.
    """
    from .perms import secure_tree

    data_dir = Path(data_dir) if data_dir is not None else default_data_dir()
    data_dir.mkdir(parents=True, exist_ok=True)
    permissions = secure_tree(data_dir, shared_group)  # before anything is read or written there
    if database_url is None:
        _create_private(data_dir / DB_NAME)  # SQLite gives its -wal and -shm files the database's mode
    store = Store(data_dir, _make_engine(data_dir, database_url), actor or Actor())
    store.permissions = permissions
    try:
        store._start(verify=verify, stale_age_s=stale_age_s)
    except BaseException:
        store.close()
        raise
    return store


def _create_private(path: Path) -> None:
    from . import perms

    if path.exists():
        return
    fd = os.open(path, os.O_WRONLY | os.O_CREAT, perms.file_mode())
    try:
        if os.name == "posix":
            os.fchmod(fd, perms.file_mode())
    finally:
        os.close(fd)
    perms.apply_to_new(path, is_dir=False)


class Store:
    """Use :func:`open_store`.  Every change goes through one transaction that also writes its audit row."""

    def __init__(self, data_dir: Path, engine: sa.Engine, actor: Actor) -> None:
        self.data_dir = data_dir
        self.engine = engine
        self.actor = actor
        self.files = FileStore(data_dir)
        self.last_reconcile: ReconcileReport | None = None
        self._now = _utcnow  # injectable (the login policy's tests)
        self.permissions = None  # what opening fixed (woundview.records.perms.PermissionReport)

    # -- plumbing -------------------------------------------------------------------------------
    @property
    def dialect(self) -> str:
        return self.engine.dialect.name

    def close(self) -> None:
        self.engine.dispose()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _write(self):
        return _Tx(self.engine, write=True)

    def _read(self):
        return _Tx(self.engine, write=False)

    def _start(self, *, verify: str, stale_age_s: float) -> None:
        try:
            with self.engine.connect() as conn:
                check = "ok"
                if self.dialect == "sqlite":
                    rows = [r[0] for r in conn.exec_driver_sql("PRAGMA quick_check").fetchall()]
                    check = "ok" if rows == ["ok"] else "; ".join(rows[:5])
                conn.rollback()
        except sa.exc.DatabaseError as exc:
            raise StoreError(
                f"{self._where()}: cannot open the database ({exc.orig}); restore it from "
                f"{self.data_dir / BACKUP_DIR} or a copy"
            ) from exc
        if check != "ok":
            raise StoreError(
                f"{self._where()}: the database is damaged (quick_check: {check}); restore it from a backup"
            )
        migrate(self.engine, backup=self._backup)
        self.migrate_identifier_folders()
        self.last_reconcile = self.reconcile(verify=verify, stale_age_s=stale_age_s)
        self.last_reconcile.quick_check = check
        if not self.last_reconcile.ok:
            log.warning("store %s: %s", self._where(), self.last_reconcile.summary())

    def _where(self) -> str:
        if self.dialect == "sqlite":
            return str(self.data_dir / DB_NAME)
        return self.engine.url.render_as_string(hide_password=True)

    def _backup(self, version: int) -> Path | None:
        from .perms import apply_to_new

        if self.dialect == "sqlite":
            dest = backup_sqlite(self.data_dir / DB_NAME, self.data_dir / BACKUP_DIR, version)
        else:
            dest = backup_postgresql(self.engine.url, self.data_dir / BACKUP_DIR, version)
        if dest is not None:
            apply_to_new(self.data_dir / BACKUP_DIR, is_dir=True)
            apply_to_new(Path(dest), is_dir=False)
        return dest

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

    def schema_version(self) -> int:
        with self._read() as conn:
            return get_version(conn)

    def _audit(
        self,
        conn: sa.Connection,
        action: str,
        actor: Actor | None,
        *,
        patient_id: int | None = None,
        wound_id: int | None = None,
        **detail: Any,
    ) -> None:
        a = actor or self.actor
        conn.execute(
            m.audit_log.insert().values(
                at=self._now(),
                actor=a.username[:80],
                role=a.role,
                action=action,
                patient_id=patient_id,
                wound_id=wound_id,
                origin=a.origin,
                detail=detail,
            )
        )

    def log_action(
        self,
        action: str,
        *,
        actor: Actor | None = None,
        patient_id: int | None = None,
        wound_id: int | None = None,
        **detail: Any,
    ) -> None:
        """Audit an action done outside the store (viewing a wound, a download, a login from the app)."""
        with self._write() as conn:
            self._audit(conn, action, actor, patient_id=patient_id, wound_id=wound_id, **detail)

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

    # -- patients, wounds, visits ---------------------------------------------------------------
    def create_patient(
        self,
        *,
        pseudonym: str | None = None,
        name: str | None = None,
        external_ref: str | None = None,
        birth_date: str | None = None,
        actor: Actor | None = None,
    ) -> int:
        """A patient known by a pseudonym (random unless given); name and record number are optional."""
        pseudonym = check_identifier("pseudonym", pseudonym or "P-" + secrets.token_hex(5).upper())
        with self._write() as conn:
            if conn.execute(sa.select(m.patients.c.id).where(m.patients.c.pseudonym == pseudonym)).first():
                raise StoreError(f"patient {pseudonym}: already in the store")
            pid = conn.execute(
                m.patients.insert().values(
                    pseudonym=pseudonym,
                    name=name,
                    external_ref=external_ref,
                    birth_date=birth_date,
                    created_at=_utcnow(),
                )
            ).inserted_primary_key[0]
            self._audit(conn, "create_patient", actor, patient_id=pid)
        return int(pid)

    def find_patient(self, pseudonym: str) -> int | None:
        with self._read() as conn:
            r = conn.execute(sa.select(m.patients.c.id).where(m.patients.c.pseudonym == pseudonym)).first()
        return None if r is None else int(r[0])

    def patient(self, patient_id: int) -> dict[str, Any]:
        with self._read() as conn:
            r = conn.execute(sa.select(m.patients).where(m.patients.c.id == patient_id)).mappings().first()
        if r is None:
            raise StoreError(f"patient {patient_id}: not in the store")
        return dict(r)

    def add_wound(
        self,
        patient_id: int,
        body_site: str,
        *,
        label: str | None = None,
        clock_reference: str = "head",
        body_site_code: str | None = None,
        head_direction: Sequence[float] | None = None,
        actor: Actor | None = None,
    ) -> int:
        """A wound at ``body_site``; ``clock_reference`` "head" (head at 12) or "heel" (on a foot, heel at 12)."""
        if clock_reference not in CLOCK_REFERENCES:
            raise InputError(f"clock reference {clock_reference!r}: expected one of {CLOCK_REFERENCES}")
        if not body_site or not body_site.strip():
            raise InputError("body site: expected a description such as 'left heel'")
        with self._write() as conn:
            if not conn.execute(sa.select(m.patients.c.id).where(m.patients.c.id == patient_id)).first():
                raise StoreError(f"patient {patient_id}: not in the store")
            n = conn.execute(
                sa.select(sa.func.count()).select_from(m.wounds).where(m.wounds.c.patient_id == patient_id)
            ).scalar()
            wid = conn.execute(
                m.wounds.insert().values(
                    patient_id=patient_id,
                    label=label or f"W{n + 1}",
                    body_site=body_site.strip(),
                    body_site_code=body_site_code,
                    clock_reference=clock_reference,
                    created_at=_utcnow(),
                    head_direction=None if head_direction is None else [float(v) for v in head_direction],
                )
            ).inserted_primary_key[0]
            self._audit(conn, "add_wound", actor, patient_id=patient_id, wound_id=wid)
        return int(wid)

    def wound(self, wound_id: int) -> dict[str, Any]:
        with self._read() as conn:
            r = conn.execute(sa.select(m.wounds).where(m.wounds.c.id == wound_id)).mappings().first()
        if r is None:
            raise StoreError(f"wound {wound_id}: not in the store")
        return dict(r)

    def wounds_of(self, patient_id: int) -> list[dict[str, Any]]:
        with self._read() as conn:
            return [
                dict(r)
                for r in conn.execute(
                    sa.select(m.wounds).where(m.wounds.c.patient_id == patient_id).order_by(m.wounds.c.id)
                ).mappings()
            ]

    def add_visit(
        self,
        wound_id: int,
        visited_at: datetime | str | None = None,
        *,
        operator_id: int | None = None,
        note: str | None = None,
        actor: Actor | None = None,
    ) -> int:
        with self._write() as conn:
            w = self._wound_row(conn, wound_id)
            vid = self._insert_visit(conn, w, visited_at, operator_id, note, actor)
        return vid

    def _wound_row(self, conn, wound_id: int):
        w = conn.execute(
            sa.select(m.wounds.c.id, m.wounds.c.patient_id, m.patients.c.pseudonym)
            .join(m.patients, m.patients.c.id == m.wounds.c.patient_id)
            .where(m.wounds.c.id == wound_id)
        ).first()
        if w is None:
            raise StoreError(f"wound {wound_id}: not in the store")
        return w

    def _insert_visit(self, conn, w, visited_at, operator_id, note, actor) -> int:
        vid = conn.execute(
            m.visits.insert().values(
                wound_id=w.id, visited_at=to_utc_naive(visited_at) or _utcnow(), operator_id=operator_id, note=note
            )
        ).inserted_primary_key[0]
        self._audit(conn, "add_visit", actor, patient_id=w.patient_id, wound_id=w.id, visit_id=int(vid))
        return int(vid)

    def visit(self, visit_id: int) -> dict[str, Any]:
        with self._read() as conn:
            r = conn.execute(sa.select(m.visits).where(m.visits.c.id == visit_id)).mappings().first()
        if r is None:
            raise StoreError(f"visit {visit_id}: not in the store")
        return dict(r)

    # -- measurements ---------------------------------------------------------------------------
    def save_measurement(
        self,
        wound_id: int,
        measure_dir: str | Path,
        *,
        visit_id: int | None = None,
        visited_at: datetime | str | None = None,
        device: dict | None = None,
        source: dict | None = None,
        extra_files: dict[str, Path] | None = None,
        parameters: dict | None = None,
        reason: str | None = None,
        capture_id: int | None = None,
        make_current: bool = True,
        algorithm_version: str | None = None,
        actor: Actor | None = None,
    ) -> Saved:
        """Store a ``woundview measure`` output folder as a new visit (or a new version in ``visit_id``).

        Files first (each atomically, SHA-256 recorded), then one transaction
        with the visit, capture, file rows, measurement version and audit row.
        ``capture_id``: the version is of that capture (another outline of the same sweep) instead of a new
        one.  ``make_current``: the new version becomes the visit's current one (audited).
        """
        extra = dict(extra_files or {})
        shared = {r: p for r, p in extra.items() if r.startswith("capture/")}
        own = {r: p for r, p in extra.items() if not r.startswith("capture/")}
        saved = self.save_visit(
            wound_id,
            [NewVersion(Path(measure_dir), reason or "measured", own, parameters, algorithm_version)],
            current=0 if make_current else None,
            visit_id=visit_id,
            capture_id=capture_id,
            visited_at=visited_at,
            device=device,
            source=source,
            capture_files=shared,
            actor=actor,
        )
        return saved[0]

    def save_visit(
        self,
        wound_id: int,
        versions: Sequence[NewVersion],
        *,
        current: int | None,
        visit_id: int | None = None,
        capture_id: int | None = None,
        visited_at: datetime | str | None = None,
        device: dict | None = None,
        source: dict | None = None,
        capture_files: dict[str, Path] | None = None,
        actor: Actor | None = None,
    ) -> list[Saved]:
        """Several versions of one sweep (the app's automatic result and its corrections) as one capture of one
        visit, numbered in the order given, with ``versions[current]`` the visit's current version — all in one
        transaction (files first), so the store holds exactly what the app showed or nothing.

        ``visit_id``/``capture_id``: add the versions to that visit (and capture) instead of new ones.
        ``capture_files``: files of the sweep itself (raw frames, role ``capture/…``), stored once for all its
        versions.  ``current`` None: the visit's current version stays (a new visit: its last version)."""
        if not versions:
            raise InputError("save: no measurement version given")
        if current is not None and not 0 <= current < len(versions):
            raise InputError(f"save: current version {current + 1} is not among the {len(versions)} given")
        with self._read() as conn:
            w = self._wound_row(conn, wound_id)
            if capture_id is not None:
                cap = conn.execute(
                    sa.select(m.captures.c.folder, m.captures.c.visit_id).where(m.captures.c.id == capture_id)
                ).first()
                if cap is None:
                    raise StoreError(f"capture {capture_id}: not in the store")
                if visit_id is not None and cap.visit_id != visit_id:
                    raise StoreError(f"capture {capture_id} belongs to visit {cap.visit_id}, not visit {visit_id}")
                visit_id = int(cap.visit_id)
        cap_folder = cap.folder if capture_id is not None else f"{patient_folder(w.patient_id)}/{secrets.token_hex(8)}"
        shared_rows = [
            self._put_file(role, Path(p), f"{cap_folder}/{role}") for role, p in sorted((capture_files or {}).items())
        ]
        prepared = []
        for i, v in enumerate(versions):
            # the first version of a new capture keeps the layout of a one-version capture (its files at the top)
            sub = cap_folder if (capture_id is None and i == 0) else f"{cap_folder}/{secrets.token_hex(4)}"
            prepared.append(self._put_version_files(v, sub))
        with self._write() as conn:
            w = self._wound_row(conn, wound_id)  # it may have been deleted meanwhile
            new_visit = visit_id is None
            if visit_id is None:
                visit_id = self._insert_visit(conn, w, visited_at, None, None, actor)
            else:
                self._check_visit(conn, visit_id, wound_id)
            if capture_id is None:
                first_doc, first_rows = prepared[0][0], prepared[0][1]
                dev = device
                if dev is None:
                    dev = first_doc.get("device") if isinstance(first_doc.get("device"), dict) else None
                manifest = manifest_sha256({r["role"]: r["sha256"] for r in shared_rows + first_rows})
                capture_id = int(
                    conn.execute(
                        m.captures.insert().values(
                            visit_id=visit_id,
                            folder=cap_folder,
                            manifest_sha256=manifest,
                            device=dev,
                            source=source,
                            created_at=_utcnow(),
                        )
                    ).inserted_primary_key[0]
                )
                if shared_rows:
                    conn.execute(m.capture_files.insert(), [dict(r, capture_id=capture_id) for r in shared_rows])
            shared_hashes = {
                r["role"]: r["sha256"]
                for r in conn.execute(
                    sa.select(m.capture_files.c.role, m.capture_files.c.sha256).where(
                        m.capture_files.c.capture_id == capture_id, m.capture_files.c.measurement_id.is_(None)
                    )
                ).mappings()
            }
            out = []
            prior = conn.execute(sa.select(m.visits.c.current_measurement_id).where(m.visits.c.id == visit_id)).scalar()
            if prior is None and current is None and not new_visit:
                # a visit saved before current versions were recorded: its newest version is what it showed;
                # pinned (audited) so that a version added now does not become current by being newest
                newest = conn.execute(
                    sa.select(m.measurements.c.id)
                    .where(m.measurements.c.visit_id == visit_id)
                    .order_by(m.measurements.c.version.desc())
                    .limit(1)
                ).scalar()
                if newest is not None:
                    self._set_current(conn, visit_id, int(newest), actor, w=w, audit=True)
                    prior = int(newest)
            cur_index = current if current is not None else (len(versions) - 1 if prior is None else None)
            for i, (v, (doc, rows, params)) in enumerate(zip(versions, prepared)):
                version_sha = manifest_sha256({**shared_hashes, **{r["role"]: r["sha256"] for r in rows}})
                saved = self._insert_version(
                    conn,
                    visit_id,
                    capture_id,
                    doc,
                    version_sha,
                    parameters=params,
                    reason=v.reason or "measured",
                    supersedes=None,
                    actor=actor,
                    algorithm_version=v.algorithm_version,
                )
                conn.execute(
                    m.capture_files.insert(),
                    [dict(r, capture_id=capture_id, measurement_id=saved.measurement_id) for r in rows],
                )
                self._audit(
                    conn,
                    "save_measurement",
                    actor,
                    patient_id=w.patient_id,
                    wound_id=w.id,
                    visit_id=visit_id,
                    measurement_id=saved.measurement_id,
                    version=saved.version,
                    capture_sha256=version_sha,
                    current=(i == cur_index),
                )
                out.append(saved)
            if cur_index is not None:  # a new visit's first current version is audited in its save row
                self._set_current(conn, visit_id, out[cur_index].measurement_id, actor, w=w, audit=prior is not None)
        return out

    def _put_file(self, role: str, src: Path, rel: str) -> dict:
        digest, size = self.files.put(src, rel)
        return {"role": role, "relpath": rel, "sha256": digest, "size_bytes": size}

    def _put_version_files(self, v: NewVersion, sub: str) -> tuple[dict, list[dict], dict]:
        """One version's files into ``sub`` → (its measurements document as stored, file rows, parameters)."""
        folder = read_measure_folder(v.folder)
        files = dict(folder.files)
        for role, p in (v.extra_files or {}).items():
            files[role] = Path(p)
        rows = []
        for role, src in sorted(files.items()):
            try:
                name = src.relative_to(folder.path).as_posix()
            except ValueError:
                name = f"{role.replace('/', '_')}{src.suffix}"
            rows.append(self._put_file(role, src, f"{sub}/{name}"))
        # what is recorded is what was stored: parse the stored copy, not the source (which may change)
        stored_json = self.files.path(f"{sub}/measurements.json")
        doc = validate_measurements(json.loads(stored_json.read_text()), str(stored_json))
        parameters = dict(v.parameters or {})
        recon = next((r for r in rows if r["role"] == "reconstruction"), None)
        if recon is not None and "reconstruction" not in parameters:
            try:
                rj = json.loads(self.files.path(recon["relpath"]).read_text())
                parameters["reconstruction"] = {
                    k: rj.get(k)
                    for k in ("registration", "mesher", "reference_frame")
                    if isinstance(rj, dict) and k in rj
                }
            except (OSError, ValueError):
                pass
        return doc, rows, parameters

    # -- the current version --------------------------------------------------------------------
    def _set_current(
        self, conn, visit_id: int, measurement_id: int, actor: Actor | None, *, w=None, audit: bool = True
    ) -> None:
        row = conn.execute(
            sa.select(m.measurements.c.visit_id, m.measurements.c.version).where(m.measurements.c.id == measurement_id)
        ).first()
        if row is None or row.visit_id != visit_id:
            raise StoreError(f"measurement {measurement_id}: not a version of visit {visit_id}")
        before = conn.execute(sa.select(m.visits.c.current_measurement_id).where(m.visits.c.id == visit_id)).scalar()
        if before == measurement_id:
            return
        if w is None:
            w = conn.execute(
                sa.select(m.wounds.c.id, m.wounds.c.patient_id)
                .join(m.visits, m.visits.c.wound_id == m.wounds.c.id)
                .where(m.visits.c.id == visit_id)
            ).first()
        old_version = (
            None
            if before is None
            else conn.execute(sa.select(m.measurements.c.version).where(m.measurements.c.id == before)).scalar()
        )
        conn.execute(m.visits.update().where(m.visits.c.id == visit_id).values(current_measurement_id=measurement_id))
        if audit:
            self._audit(
                conn,
                "set_current_version",
                actor,
                patient_id=w.patient_id,
                wound_id=w.id,
                visit_id=visit_id,
                measurement_id=measurement_id,
                version=int(row.version),
                previous_version=old_version,
            )

    def set_current_version(self, visit_id: int, version: int, *, actor: Actor | None = None) -> int:
        """Make ``version`` the visit's current version (what history, reopening and exports show); audited.
        → its measurement id."""
        with self._write() as conn:
            mid = conn.execute(
                sa.select(m.measurements.c.id).where(
                    m.measurements.c.visit_id == visit_id, m.measurements.c.version == version
                )
            ).scalar()
            if mid is None:
                if conn.execute(sa.select(m.visits.c.id).where(m.visits.c.id == visit_id)).first() is None:
                    raise StoreError(f"visit {visit_id}: not in the store")
                raise StoreError(f"visit {visit_id}: no version {version}")
            self._set_current(conn, visit_id, int(mid), actor)
        return int(mid)

    def current_measurement(self, visit_id: int) -> dict[str, Any] | None:
        """The visit's current version (``visits.current_measurement_id``), None when it holds none."""
        with self._read() as conn:
            r = (
                conn.execute(
                    sa.select(m.measurements)
                    .join(m.visits, m.visits.c.current_measurement_id == m.measurements.c.id)
                    .where(m.visits.c.id == visit_id)
                )
                .mappings()
                .first()
            )
            if r is None:  # a visit saved by code that does not set it (none of ours): its newest version
                r = (
                    conn.execute(
                        sa.select(m.measurements)
                        .where(m.measurements.c.visit_id == visit_id)
                        .order_by(m.measurements.c.version.desc())
                        .limit(1)
                    )
                    .mappings()
                    .first()
                )
        return None if r is None else dict(r)

    def _check_visit(self, conn, visit_id: int, wound_id: int) -> None:
        v = conn.execute(sa.select(m.visits.c.wound_id).where(m.visits.c.id == visit_id)).first()
        if v is None:
            raise StoreError(f"visit {visit_id}: not in the store")
        if v[0] != wound_id:
            raise StoreError(f"visit {visit_id} belongs to wound {v[0]}, not wound {wound_id}")

    def _insert_version(
        self,
        conn,
        visit_id: int,
        capture_id: int | None,
        doc: dict,
        capture_sha: str | None,
        *,
        parameters: dict | None,
        reason: str,
        supersedes: int | None,
        actor: Actor | None,
        algorithm_version: str | None = None,
    ) -> Saved:
        a = actor or self.actor
        n = conn.execute(
            sa.select(sa.func.max(m.measurements.c.version)).where(m.measurements.c.visit_id == visit_id)
        ).scalar()
        version = int(n or 0) + 1
        versions = doc.get("versions") if isinstance(doc.get("versions"), dict) else {}
        params = dict(doc.get("parameters") or {}) if isinstance(doc.get("parameters"), dict) else {}
        params.update(parameters or {})
        unc = doc.get("uncertainty") or {}
        q = doc["quality"]
        mid = conn.execute(
            m.measurements.insert().values(
                visit_id=visit_id,
                capture_id=capture_id,
                version=version,
                supersedes_id=supersedes,
                created_at=_utcnow(),
                created_by=a.username,
                reason=reason,
                quality_status=q["status"],
                quality_reasons=list(q.get("reasons", [])),
                **{k: (None if doc.get(k) is None else float(doc[k])) for k in MEASUREMENT_KEYS},
                uncertainty={k: unc.get(k) for k in MEASUREMENT_KEYS},
                area_sdc_mm2=doc.get("area_sdc_mm2"),
                algorithm_version=algorithm_version or _first(versions, "woundview", "algorithm", "measure"),
                model_version=_first(versions, "segmentation_model", "model", "segmentation"),
                parameters=params,
                capture_sha256=capture_sha,
                document=doc,
            )
        ).inserted_primary_key[0]
        return Saved(visit_id, capture_id, int(mid), version)

    def correct_measurement(
        self,
        measurement_id: int,
        *,
        reason: str,
        values: dict[str, float | None] | None = None,
        uncertainty: dict[str, float | None] | None = None,
        area_sdc_mm2: float | None = None,
        quality: dict | None = None,
        parameters: dict | None = None,
        algorithm_version: str | None = None,
        actor: Actor | None = None,
    ) -> Saved:
        """A correction: a new version of the measurement carrying why, by whom and with which parameters."""
        if not reason or not reason.strip():
            raise InputError("correction: a reason is required")
        with self._write() as conn:
            old = (
                conn.execute(sa.select(m.measurements).where(m.measurements.c.id == measurement_id)).mappings().first()
            )
            if old is None:
                raise StoreError(f"measurement {measurement_id}: not in the store")
            doc = json.loads(json.dumps(old["document"]))
            for k, v in (values or {}).items():
                if k not in MEASUREMENT_KEYS:
                    raise InputError(f"correction: {k!r} is not a measurement (expected one of {MEASUREMENT_KEYS})")
                doc[k] = v
            if uncertainty:
                doc.setdefault("uncertainty", {}).update(uncertainty)
            if area_sdc_mm2 is not None:
                doc["area_sdc_mm2"] = area_sdc_mm2
            if quality is not None:  # without by_measure every number takes the corrected overall status
                doc["quality"] = {"status": quality.get("status"), "reasons": list(quality.get("reasons", []))}
                if quality.get("by_measure") is not None:
                    doc["quality"]["by_measure"] = quality["by_measure"]
            validate_measurements(doc, f"correction of measurement {measurement_id}")
            if doc["quality"]["status"] == "rejected":
                for k in MEASUREMENT_KEYS:
                    doc[k] = None
            params = dict(old["parameters"] or {})
            params.pop("reanalysis", None)  # numbers corrected by hand are no pipeline's output
            params.update(parameters or {})
            saved = self._insert_version(
                conn,
                old["visit_id"],
                old["capture_id"],
                doc,
                old["capture_sha256"],
                parameters=params,
                reason=reason.strip(),
                supersedes=measurement_id,
                actor=actor,
                algorithm_version=algorithm_version or old["algorithm_version"],
            )
            w = conn.execute(
                sa.select(m.wounds.c.id, m.wounds.c.patient_id)
                .join(m.visits, m.visits.c.wound_id == m.wounds.c.id)
                .where(m.visits.c.id == old["visit_id"])
            ).first()
            self._audit(
                conn,
                "correct_measurement",
                actor,
                patient_id=w.patient_id,
                wound_id=w.id,
                visit_id=old["visit_id"],
                measurement_id=saved.measurement_id,
                version=saved.version,
                supersedes=measurement_id,
                reason=reason.strip(),
            )
            self._set_current(conn, old["visit_id"], saved.measurement_id, actor, w=w)
        return saved

    def measurement(self, measurement_id: int) -> dict[str, Any]:
        with self._read() as conn:
            r = conn.execute(sa.select(m.measurements).where(m.measurements.c.id == measurement_id)).mappings().first()
        if r is None:
            raise StoreError(f"measurement {measurement_id}: not in the store")
        return dict(r)

    def measurement_versions(self, visit_id: int) -> list[dict[str, Any]]:
        with self._read() as conn:
            return [
                dict(r)
                for r in conn.execute(
                    sa.select(m.measurements)
                    .where(m.measurements.c.visit_id == visit_id)
                    .order_by(m.measurements.c.version)
                ).mappings()
            ]

    def capture_files(self, capture_id: int) -> dict[str, tuple[Path, str]]:
        """role → (path in the file store, recorded SHA-256) of the capture and of the version it was first
        saved with (a capture holding several versions: :meth:`measurement_files` for each)."""
        with self._read() as conn:
            first = conn.execute(
                sa.select(sa.func.min(m.measurements.c.id)).where(m.measurements.c.capture_id == capture_id)
            ).scalar()
        return self._files(capture_id, first)

    def measurement_files(self, measurement_id: int) -> dict[str, tuple[Path, str]]:
        """role → (path, recorded SHA-256) of one version: its capture's own files (raw frames) and its own
        (measurements.json, meshes, masks); a correction made in the store has none of its own and shows the
        files of the version it supersedes."""
        with self._read() as conn:
            r = conn.execute(
                sa.select(m.measurements.c.capture_id, m.measurements.c.supersedes_id).where(
                    m.measurements.c.id == measurement_id
                )
            ).first()
            if r is None:
                raise StoreError(f"measurement {measurement_id}: not in the store")
            own, seen = measurement_id, set()
            while own is not None and own not in seen:  # the version whose files these numbers were made on
                seen.add(own)
                has = conn.execute(
                    sa.select(m.capture_files.c.id).where(m.capture_files.c.measurement_id == own).limit(1)
                ).first()
                if has is not None:
                    break
                own = conn.execute(sa.select(m.measurements.c.supersedes_id).where(m.measurements.c.id == own)).scalar()
        if r.capture_id is None:
            return {}
        return self._files(int(r.capture_id), own)

    def _files(self, capture_id: int, measurement_id: int | None) -> dict[str, tuple[Path, str]]:
        c = m.capture_files.c
        cond = c.measurement_id.is_(None)
        if measurement_id is not None:
            cond = sa.or_(cond, c.measurement_id == measurement_id)
        with self._read() as conn:
            rows = conn.execute(
                sa.select(c.role, c.relpath, c.sha256, c.measurement_id).where(c.capture_id == capture_id, cond)
            ).all()
        out = {r.role: (self.files.path(r.relpath), r.sha256) for r in rows if r.measurement_id is None}
        out.update({r.role: (self.files.path(r.relpath), r.sha256) for r in rows if r.measurement_id is not None})
        return out

    def mesh_file(self, visit_id: int, role: str = "mesh") -> Path:
        """The mesh (``mesh`` or ``wound_bed``) of a visit's current version, checked against its SHA-256.

        For the app's side-by-side view of two visits: ``Mesh.load_ply(store.mesh_file(v))``.
        """
        from .files import sha256_file

        row = self.current_measurement(visit_id)
        if row is None or row["capture_id"] is None:
            raise StoreError(f"visit {visit_id}: no stored capture")
        files = self.measurement_files(row["id"])
        if role not in files:
            raise StoreError(f"visit {visit_id}: no {role}.ply stored")
        path, digest = files[role]
        if not path.is_file() or sha256_file(path) != digest:
            raise StoreError(f"{path}: missing or damaged (SHA-256 differs from the record)")
        return path

    def capture(self, capture_id: int) -> dict[str, Any]:
        with self._read() as conn:
            r = conn.execute(sa.select(m.captures).where(m.captures.c.id == capture_id)).mappings().first()
        if r is None:
            raise StoreError(f"capture {capture_id}: not in the store")
        return dict(r)

    def has_capture(self, wound_id: int, manifest_sha256: str) -> bool:
        with self._read() as conn:
            return (
                conn.execute(
                    sa.select(m.captures.c.id)
                    .join(m.visits, m.visits.c.id == m.captures.c.visit_id)
                    .where(m.visits.c.wound_id == wound_id, m.captures.c.manifest_sha256 == manifest_sha256)
                ).first()
                is not None
            )

    def visit_with_capture_files(self, wound_id: int, manifest: str) -> int | None:
        """The visit of ``wound_id`` whose capture holds exactly these sweep files (``capture/…`` roles; the
        :func:`manifest_sha256` of role → SHA-256), or None."""
        c = m.capture_files.c
        with self._read() as conn:
            rows = conn.execute(
                sa.select(m.captures.c.id, m.captures.c.visit_id, c.role, c.sha256)
                .join(m.visits, m.visits.c.id == m.captures.c.visit_id)
                .join(m.capture_files, c.capture_id == m.captures.c.id)
                .where(m.visits.c.wound_id == wound_id, c.measurement_id.is_(None))
            ).all()
        by_capture: dict[int, tuple[int, dict[str, str]]] = {}
        for r in rows:
            by_capture.setdefault(int(r.id), (int(r.visit_id), {}))[1][r.role] = r.sha256
        for visit_id, hashes in by_capture.values():
            if manifest_sha256(hashes) == manifest:
                return visit_id
        return None

    # -- observations ---------------------------------------------------------------------------
    def add_observation(
        self,
        visit_id: int,
        *,
        undermining: Sequence[dict] = (),
        tunnelling: Sequence[dict] = (),
        tissue: dict[str, float] | None = None,
        exudate_amount: str | None = None,
        exudate_type: str | None = None,
        note: str | None = None,
        actor: Actor | None = None,
    ) -> int:
        """What the clinician saw that the camera cannot.

        ``undermining``: ``[{"depth_mm": 15, "from_clock": 12, "to_clock": 3}]``;
        ``tunnelling``: ``[{"depth_mm": 20, "clock": 6}]`` (clock positions 1–12,
        the wound's clock reference); ``tissue``: percentages by type summing to ≤ 100.
        """
        und = [_check_clock_item(u, ("from_clock", "to_clock"), "undermining") for u in undermining]
        tun = [_check_clock_item(t, ("clock",), "tunnelling") for t in tunnelling]
        tissue = dict(tissue or {})
        for k, v in tissue.items():
            if k not in TISSUE_TYPES:
                raise InputError(f"tissue type {k!r}: expected one of {TISSUE_TYPES}")
            if not (0 <= float(v) <= 100):
                raise InputError(f"tissue {k}: expected a percentage 0–100, got {v!r}")
        if sum(float(v) for v in tissue.values()) > 100.0 + 1e-6:
            raise InputError(f"tissue percentages add up to {sum(tissue.values())}, more than 100")
        if exudate_amount is not None and exudate_amount not in EXUDATE_AMOUNTS:
            raise InputError(f"exudate amount {exudate_amount!r}: expected one of {EXUDATE_AMOUNTS}")
        if exudate_type is not None and exudate_type not in EXUDATE_TYPES:
            raise InputError(f"exudate type {exudate_type!r}: expected one of {EXUDATE_TYPES}")
        a = actor or self.actor
        with self._write() as conn:
            v = conn.execute(
                sa.select(m.visits.c.wound_id, m.wounds.c.patient_id)
                .join(m.wounds, m.wounds.c.id == m.visits.c.wound_id)
                .where(m.visits.c.id == visit_id)
            ).first()
            if v is None:
                raise StoreError(f"visit {visit_id}: not in the store")
            oid = conn.execute(
                m.observations.insert().values(
                    visit_id=visit_id,
                    created_at=_utcnow(),
                    created_by=a.username,
                    undermining=und,
                    tunnelling=tun,
                    tissue={k: float(v_) for k, v_ in tissue.items()},
                    exudate_amount=exudate_amount,
                    exudate_type=exudate_type,
                    note=note,
                )
            ).inserted_primary_key[0]
            self._audit(
                conn,
                "add_observation",
                actor,
                patient_id=v.patient_id,
                wound_id=v.wound_id,
                visit_id=visit_id,
                observation_id=int(oid),
            )
        return int(oid)

    def observations(self, visit_id: int) -> list[dict[str, Any]]:
        with self._read() as conn:
            return [
                dict(r)
                for r in conn.execute(
                    sa.select(m.observations).where(m.observations.c.visit_id == visit_id).order_by(m.observations.c.id)
                ).mappings()
            ]

    # -- history --------------------------------------------------------------------------------
    def wound_history(self, wound_id: int) -> WoundHistory:
        """Area, depth and volume over the wound's visits (the current version of each), PAR and the rules."""
        mv = m.measurements.c
        q = (
            sa.select(
                m.visits.c.id.label("visit_id"),
                m.visits.c.visited_at,
                mv.id,
                mv.version,
                mv.quality_status,
                mv.quality_reasons,
                mv.area_mm2,
                mv.max_depth_mm,
                mv.volume_mm3,
                mv.length_mm,
                mv.width_mm,
                mv.uncertainty,
                mv.area_sdc_mm2,
                mv.document,
            )
            .join(m.measurements, mv.id == m.visits.c.current_measurement_id)
            .where(m.visits.c.wound_id == wound_id)
            .order_by(m.visits.c.visited_at, m.visits.c.id, mv.version)
        )
        with self._read() as conn:
            rows = conn.execute(q).all()
            if not rows and conn.execute(sa.select(m.wounds.c.id).where(m.wounds.c.id == wound_id)).first() is None:
                raise StoreError(f"wound {wound_id}: not in the store")
        points = []
        for r in rows:  # one row a visit: its current version
            u = r.uncertainty or {}
            points.append(
                HistoryPoint(
                    r.visit_id,
                    as_utc(r.visited_at),
                    r.id,
                    r.version,
                    r.quality_status,
                    list(r.quality_reasons or []),
                    r.area_mm2,
                    u.get("area_mm2"),
                    r.area_sdc_mm2,
                    r.max_depth_mm,
                    u.get("max_depth_mm"),
                    r.volume_mm3,
                    u.get("volume_mm3"),
                    r.length_mm,
                    r.width_mm,
                    area_status=_area_status(r.document, r.quality_status),
                )
            )
        return compute_history(points, wound_id)

    def visits_of(self, wound_id: int) -> list[dict[str, Any]]:
        with self._read() as conn:
            return [
                dict(r)
                for r in conn.execute(
                    sa.select(m.visits)
                    .where(m.visits.c.wound_id == wound_id)
                    .order_by(m.visits.c.visited_at, m.visits.c.id)
                ).mappings()
            ]

    def latest_measurement(self, visit_id: int) -> dict[str, Any] | None:
        """The visit's current version (:meth:`current_measurement`; the name is older than the explicit one)."""
        return self.current_measurement(visit_id)

    # -- accounts -------------------------------------------------------------------------------
    def create_operator(
        self, username: str, secret: str, role: str, *, display_name: str | None = None, actor: Actor | None = None
    ) -> int:
        if role not in accounts.ROLES:
            raise InputError(f"role {role!r}: expected one of {accounts.ROLES}")
        if not username or len(username) > 80:
            raise InputError("user name: expected 1–80 characters")
        h = accounts.hash_secret(secret)
        with self._write() as conn:
            if conn.execute(sa.select(m.operators.c.id).where(m.operators.c.username == username)).first():
                raise StoreError(f"operator {username!r}: already exists")
            oid = conn.execute(
                m.operators.insert().values(
                    username=username,
                    display_name=display_name,
                    role=role,
                    secret_hash=h,
                    created_at=_utcnow(),
                    disabled=False,
                )
            ).inserted_primary_key[0]
            self._audit(conn, "create_operator", actor, operator=username, operator_role=role)
        return int(oid)

    def operators(self) -> list[dict[str, Any]]:
        """Every account, by user name: ``username, display_name, role, created_at, disabled`` (never the hash)."""
        c = m.operators.c
        q = sa.select(c.username, c.display_name, c.role, c.created_at, c.disabled).order_by(c.username)
        with self._read() as conn:
            return [dict(r) for r in conn.execute(q).mappings()]

    def disable_operator(self, username: str, *, actor: Actor | None = None) -> bool:
        """Stop ``username`` signing in (the row and its audit trail stay); audited.

        → True when it was disabled now, False when it already was.
        """
        with self._write() as conn:
            r = conn.execute(
                sa.select(m.operators.c.id, m.operators.c.disabled).where(m.operators.c.username == username)
            ).first()
            if r is None:
                raise StoreError(f"operator {username!r}: not in the store")
            if r.disabled:
                return False
            conn.execute(m.operators.update().where(m.operators.c.id == r.id).values(disabled=True))
            self._audit(conn, "disable_operator", actor, operator=username)
        return True

    def authenticate(self, username: str, secret: str, *, origin: str = "local") -> Actor | None:
        """The operator's :class:`Actor` when the secret matches, else None; every outcome is audited.

        A refused attempt (the account in back-off or locked, :meth:`login_state`) is not checked at all;
        see :meth:`sign_in` for the reason and the time to wait."""
        return self.sign_in(username, secret, origin=origin).actor

    def login_state(self, username: str) -> LoginState:
        """How ``username``'s sign-in stands: failures since its last success or unlock, locked, seconds to wait.

        Kept in the audit log (``login_failed`` rows since the last ``login`` or ``unlock_operator``), so
        it holds for every connection, every station on a shared database, and across restarts; names
        that are not accounts are counted the same way (an unknown name is answered like a known one)."""
        a = m.audit_log.c
        reset = sa.or_(
            sa.and_(a.action == "login", a.actor == username),
            sa.and_(a.action == "unlock_operator", a.detail["operator"].as_string() == username),
        )
        with self._read() as conn:
            last = conn.execute(sa.select(sa.func.max(a.id)).where(reset)).scalar()
            q = (
                sa.select(a.at)
                .where(a.action == "login_failed", a.actor == username)
                .order_by(a.id.desc())
                .limit(LOGIN_POLICY.lock_after)
            )
            if last is not None:
                q = q.where(a.id > last)
            times = [r[0] for r in conn.execute(q).all()]
        return LOGIN_POLICY.state(times, self._now())

    def sign_in(self, username: str, secret: str, *, origin: str = "local") -> SignInResult:
        """Check ``secret`` for ``username`` under the login policy (``LOGIN_POLICY``); audited either way.

        Attempts for one account are taken one at a time in this process, so any number of connections
        together get no more answered guesses than one.  An unknown or disabled name costs the same key
        derivation as a known one (its answer takes as long)."""
        with _account_lock(username):
            st = self.login_state(username)
            if st.locked or st.wait_s > 0:
                self.log_action(
                    "login_refused",
                    actor=Actor(username, "none", origin),
                    locked=st.locked,
                    failures=st.failures,
                    wait_s=round(st.wait_s),
                )
                return SignInResult(None, st)
            with self._read() as conn:
                r = conn.execute(sa.select(m.operators).where(m.operators.c.username == username)).mappings().first()
            stored = r["secret_hash"] if r is not None else _dummy_hash()
            good = accounts.verify_secret(secret, stored)
            ok = r is not None and not r["disabled"] and good
            actor = Actor(username, r["role"] if ok else "none", origin)
            with self._write() as conn:
                self._audit(conn, "login" if ok else "login_failed", actor)
                if not ok and st.failures + 1 == LOGIN_POLICY.lock_after:
                    self._audit(
                        conn, "account_locked", Actor(username, "none", origin), failures=LOGIN_POLICY.lock_after
                    )
            if ok:
                return SignInResult(actor, LoginState(0, False, 0.0))
            after = self.login_state(username)
            if after.locked:
                log.warning(
                    "sign-in: account %r locked after %d failed attempts (last from %s)",
                    username,
                    after.failures,
                    origin,
                )
            return SignInResult(None, after)

    def unlock_operator(self, username: str, *, actor: Actor | None = None) -> bool:
        """End ``username``'s lock-out or back-off (its failure count starts again); audited.

        → True when it was locked or backing off, False when there was nothing to unlock."""
        with self._read() as conn:
            if conn.execute(sa.select(m.operators.c.id).where(m.operators.c.username == username)).first() is None:
                raise StoreError(f"operator {username!r}: not in the store")
        st = self.login_state(username)
        with self._write() as conn:
            self._audit(conn, "unlock_operator", actor, operator=username, failures=st.failures)
        return st.failures > 0

    # -- audit ----------------------------------------------------------------------------------
    def audit_entries(
        self, *, wound_id: int | None = None, action: str | None = None, limit: int | None = None
    ) -> list[dict[str, Any]]:
        q = sa.select(m.audit_log).order_by(m.audit_log.c.id)
        if wound_id is not None:
            q = q.where(m.audit_log.c.wound_id == wound_id)
        if action is not None:
            q = q.where(m.audit_log.c.action == action)
        if limit is not None:
            q = q.limit(limit)
        with self._read() as conn:
            return [dict(r) for r in conn.execute(q).mappings()]

    # -- deletion -------------------------------------------------------------------------------
    def delete_patient(self, patient_id: int, *, actor: Actor | None = None) -> dict[str, int]:
        """Delete every row and file of the patient; the audit log keeps only who did it and the counts.

        Rows go in one transaction; the patient's file folder is removed after
        the commit (a crash in between is finished by the next reconcile, which
        removes folders of patients that no longer exist).  On SQLite the WAL
        is then checkpointed and truncated, and ``secure_delete`` has zeroed the
        freed pages, so the data are gone from the database files too.
        Backups made before migrations (``backups/``) are not touched.
        """
        with self._write() as conn:
            p = conn.execute(sa.select(m.patients.c.pseudonym).where(m.patients.c.id == patient_id)).first()
            if p is None:
                raise StoreError(f"patient {patient_id}: not in the store")
            wids = sa.select(m.wounds.c.id).where(m.wounds.c.patient_id == patient_id)
            vids = sa.select(m.visits.c.id).where(m.visits.c.wound_id.in_(wids))
            cids = sa.select(m.captures.c.id).where(m.captures.c.visit_id.in_(vids))
            counts = {
                "wounds": conn.execute(sa.select(sa.func.count()).select_from(wids.subquery())).scalar(),
                "visits": conn.execute(sa.select(sa.func.count()).select_from(vids.subquery())).scalar(),
                "captures": conn.execute(sa.select(sa.func.count()).select_from(cids.subquery())).scalar(),
            }
            counts["observations"] = conn.execute(
                m.observations.delete().where(m.observations.c.visit_id.in_(vids))
            ).rowcount
            # rows that point at measurements go first (the visit's current version, a version's files)
            conn.execute(m.visits.update().where(m.visits.c.id.in_(vids)).values(current_measurement_id=None))
            counts["files"] = conn.execute(
                m.capture_files.delete().where(m.capture_files.c.capture_id.in_(cids))
            ).rowcount
            counts["measurements"] = conn.execute(
                m.measurements.delete().where(m.measurements.c.visit_id.in_(vids))
            ).rowcount
            conn.execute(m.captures.delete().where(m.captures.c.visit_id.in_(vids)))
            conn.execute(m.visits.delete().where(m.visits.c.wound_id.in_(wids)))
            conn.execute(m.wounds.delete().where(m.wounds.c.patient_id == patient_id))
            conn.execute(m.patients.delete().where(m.patients.c.id == patient_id))
            self._audit(conn, "delete_patient", actor, patient_id=patient_id, **{k: int(v) for k, v in counts.items()})
        self.files.remove_tree(patient_folder(patient_id))
        if (self.files.root / p.pseudonym).exists():  # a store not yet migrated
            self.files.remove_tree(p.pseudonym)
        if self.dialect == "sqlite":
            with self.engine.connect() as conn:
                conn.exec_driver_sql("PRAGMA wal_checkpoint(TRUNCATE)")
        return {k: int(v) for k, v in counts.items()}


class _Tx:
    """``with store._write() as conn:`` — one transaction, committed on success, rolled back on error."""

    def __init__(self, engine: sa.Engine, *, write: bool) -> None:
        self.engine, self.write = engine, write

    def __enter__(self) -> sa.Connection:
        self.conn = self.engine.connect()
        if self.write:
            self.conn = self.conn.execution_options(woundview_write=True)
        self.tx = self.conn.begin()
        return self.conn

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                self.tx.commit()
            else:
                self.tx.rollback()
        finally:
            self.conn.close()


_APP_VERSION = re.compile(r"app version (\d+):")


def version_label(reason: str | None) -> str:
    """The words a version is shown with everywhere (the app, a reopened visit, exports): its reason, as the
    app saves it ("automatic", "added a region on image 1 …"); a version measured outside the app reads
    "automatic"; saves before schema 3 wrote "app version N: <label>"."""
    reason = (reason or "measured").strip()
    mt = _APP_VERSION.match(reason)
    label = reason[mt.end() :].strip() if mt else reason
    return "automatic" if label == "measured" else label


def _area_status(doc: Any, overall: str) -> str:
    """area_mm2's own status in a stored document (``quality.by_measure``); older documents: the overall one."""
    q = doc.get("quality") if isinstance(doc, dict) else None
    bm = q.get("by_measure") if isinstance(q, dict) else None
    a = bm.get("area_mm2") if isinstance(bm, dict) else None
    s = a.get("status") if isinstance(a, dict) else None
    return s if s in QUALITY_STATUSES else overall


def _first(d: dict, *keys: str) -> str | None:
    for k in keys:
        if d.get(k) is not None:
            return str(d[k])
    return None


def _check_clock_item(item: dict, clock_keys: tuple[str, ...], what: str) -> dict:
    if not isinstance(item, dict):
        raise InputError(f"{what}: expected an object with depth_mm and {', '.join(clock_keys)}")
    out = {}
    try:
        depth = float(item["depth_mm"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{what}: depth_mm missing or not a number in {item!r}") from exc
    if not (0 <= depth < 1000):
        raise InputError(f"{what}: depth_mm {depth} out of range")
    out["depth_mm"] = depth
    for k in clock_keys:
        v = item.get(k)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not (1 <= v <= 12) or v != int(v):
            raise InputError(
                f"{what}: {k} must be a clock position 1–12 (12 = toward the head, or the heel on a foot), got {v!r}"
            )
        out[k] = int(v)
    return out
