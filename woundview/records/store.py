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

The :class:`Store` is composed of one mixin per topic (each module says which members of the store it
relies on): :mod:`.patients` (patients, wounds, visits, observations, deleting a patient), :mod:`.versions`
(saving and correcting versions, the current version), :mod:`.measurements` (reading versions, files,
history), :mod:`.operators` (accounts, sign-in), :mod:`.reconcile` (files against rows).  This module opens
the store and holds what they share: transactions, the audit log, backups.  The names the rest of woundview
imports from here are re-exported.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy import event

from ..errors import StoreError
from . import models as m
from .base import Actor, _Tx, _utcnow, as_utc, patient_folder, to_utc_naive
from .files import FileStore
from .measurements import MeasurementsMixin
from .migrations import backup_postgresql, backup_sqlite, get_version, migrate
from .operators import LOGIN_POLICY, LoginPolicy, LoginState, OperatorsMixin, SignInResult
from .patients import CLOCK_REFERENCES, EXUDATE_AMOUNTS, EXUDATE_TYPES, TISSUE_TYPES, PatientsMixin
from .reconcile import ReconcileMixin, ReconcileReport
from .versions import NewVersion, Saved, VersionsMixin, version_label

__all__ = [
    "BACKUP_DIR",
    "CLOCK_REFERENCES",
    "DB_NAME",
    "EXUDATE_AMOUNTS",
    "EXUDATE_TYPES",
    "LOGIN_POLICY",
    "TISSUE_TYPES",
    "Actor",
    "LoginPolicy",
    "LoginState",
    "NewVersion",
    "ReconcileReport",
    "Saved",
    "SignInResult",
    "Store",
    "StoreError",
    "as_utc",
    "default_data_dir",
    "open_store",
    "patient_folder",
    "to_utc_naive",
    "version_label",
]

log = logging.getLogger(__name__)

DB_NAME = "woundview.sqlite"
BACKUP_DIR = "backups"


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


class Store(PatientsMixin, VersionsMixin, MeasurementsMixin, OperatorsMixin, ReconcileMixin):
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

    def _dicts(self, query) -> list[dict[str, Any]]:
        """Every row of ``query`` as a dict, read in one transaction (the topic modules' lists)."""
        with self._read() as conn:
            return [dict(r) for r in conn.execute(query).mappings()]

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

    def schema_version(self) -> int:
        with self._read() as conn:
            return get_version(conn)

    # -- audit ----------------------------------------------------------------------------------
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
        return self._dicts(q)
