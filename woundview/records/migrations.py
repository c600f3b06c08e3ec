"""Forward-only schema migrations, one transaction each.

The schema version lives in SQLite's ``PRAGMA user_version`` (written inside
the migration's transaction, so a crash leaves the old version *and* the old
schema) and, on PostgreSQL, in a one-row table ``woundview_schema``.  A
database newer than this code is refused rather than guessed at.  Before the
first migration step on an existing database the store makes a backup
(:func:`backup_sqlite`); PostgreSQL is backed up with ``pg_dump`` when it is on
the PATH.

Each step defines the tables it creates with its *own* ``MetaData``: a step,
once released, never changes, so that every database goes through the same
steps whatever version it started from.  That is why the tables here repeat
:mod:`woundview.records.models` column for column (pylint's duplicate-code check
is off for this module): the models follow the current schema, a step never does.
"""

# pylint: disable=duplicate-code

from __future__ import annotations

import glob
import logging
import shutil
import sqlite3
import subprocess
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path

import sqlalchemy as sa

log = logging.getLogger(__name__)


def _triggers_append_only(conn: sa.Connection, table: str, *, deletes: bool, message: str) -> None:
    """Triggers that refuse UPDATE (and DELETE when ``deletes``) on ``table``, in SQLite and PostgreSQL."""
    if conn.dialect.name == "sqlite":
        conn.exec_driver_sql(
            f"CREATE TRIGGER {table}_no_update BEFORE UPDATE ON {table} BEGIN SELECT RAISE(ABORT, '{message}'); END"
        )
        if deletes:
            conn.exec_driver_sql(
                f"CREATE TRIGGER {table}_no_delete BEFORE DELETE ON {table} BEGIN SELECT RAISE(ABORT, '{message}'); END"
            )
    elif conn.dialect.name == "postgresql":
        fn = f"woundview_refuse_{table}"
        conn.exec_driver_sql(
            f"CREATE FUNCTION {fn}() RETURNS trigger LANGUAGE plpgsql AS $$ BEGIN RAISE EXCEPTION '{message}'; END $$"
        )
        ops = "UPDATE OR DELETE" if deletes else "UPDATE"
        conn.exec_driver_sql(
            f"CREATE TRIGGER {table}_append_only BEFORE {ops} ON {table} FOR EACH ROW EXECUTE FUNCTION {fn}()"
        )
        if deletes:
            conn.exec_driver_sql(
                f"CREATE TRIGGER {table}_no_truncate BEFORE TRUNCATE ON {table} "
                f"FOR EACH STATEMENT EXECUTE FUNCTION {fn}()"
            )
    else:  # pragma: no cover - only the two dialects are supported
        raise NotImplementedError(conn.dialect.name)


#: ids are never reused (SQLite AUTOINCREMENT; PostgreSQL sequences never reuse): the audit log names
#: patients and wounds by id, and a deleted patient's id must not come back as someone else's
_AUTOINC = {"sqlite_autoincrement": True}


def _m1_first_schema(conn: sa.Connection) -> None:
    """Patients, wounds, operators, visits, captures and their files, measurement versions, the audit log."""
    md = sa.MetaData()
    sa.Table(
        "patients",
        md,
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("pseudonym", sa.String(40), nullable=False, unique=True),
        sa.Column("name", sa.String(200)),
        sa.Column("external_ref", sa.String(100)),
        sa.Column("birth_date", sa.String(10)),
        sa.Column("created_at", sa.DateTime, nullable=False),
        **_AUTOINC,
    )
    sa.Table(
        "wounds",
        md,
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("patient_id", sa.Integer, sa.ForeignKey("patients.id"), nullable=False, index=True),
        sa.Column("label", sa.String(40), nullable=False),
        sa.Column("body_site", sa.String(200), nullable=False),
        sa.Column("body_site_code", sa.String(40)),
        sa.Column("clock_reference", sa.String(10), nullable=False),
        sa.Column("created_at", sa.DateTime, nullable=False),
        **_AUTOINC,
    )
    sa.Table(
        "operators",
        md,
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("username", sa.String(80), nullable=False, unique=True),
        sa.Column("display_name", sa.String(200)),
        sa.Column("role", sa.String(20), nullable=False),
        sa.Column("secret_hash", sa.String(300), nullable=False),
        sa.Column("created_at", sa.DateTime, nullable=False),
        sa.Column("disabled", sa.Boolean, nullable=False),
        **_AUTOINC,
    )
    sa.Table(
        "visits",
        md,
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("wound_id", sa.Integer, sa.ForeignKey("wounds.id"), nullable=False),
        sa.Column("visited_at", sa.DateTime, nullable=False),
        sa.Column("operator_id", sa.Integer, sa.ForeignKey("operators.id")),
        sa.Column("note", sa.Text),
        **_AUTOINC,
    )
    sa.Table(
        "captures",
        md,
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("visit_id", sa.Integer, sa.ForeignKey("visits.id"), nullable=False, index=True),
        sa.Column("folder", sa.String(300), nullable=False),
        sa.Column("manifest_sha256", sa.String(64), nullable=False, index=True),
        sa.Column("device", sa.JSON),
        sa.Column("source", sa.JSON),
        sa.Column("created_at", sa.DateTime, nullable=False),
        **_AUTOINC,
    )
    sa.Table(
        "capture_files",
        md,
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("capture_id", sa.Integer, sa.ForeignKey("captures.id"), nullable=False, index=True),
        sa.Column("role", sa.String(80), nullable=False),
        sa.Column("relpath", sa.String(400), nullable=False, unique=True),
        sa.Column("sha256", sa.String(64), nullable=False),
        sa.Column("size_bytes", sa.BigInteger, nullable=False),
        **_AUTOINC,
    )
    values = (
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
    sa.Table(
        "measurements",
        md,
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("visit_id", sa.Integer, sa.ForeignKey("visits.id"), nullable=False),
        sa.Column("capture_id", sa.Integer, sa.ForeignKey("captures.id")),
        sa.Column("version", sa.Integer, nullable=False),
        sa.Column("supersedes_id", sa.Integer, sa.ForeignKey("measurements.id")),
        sa.Column("created_at", sa.DateTime, nullable=False),
        sa.Column("created_by", sa.String(80), nullable=False),
        sa.Column("reason", sa.Text),
        sa.Column("quality_status", sa.String(20), nullable=False),
        sa.Column("quality_reasons", sa.JSON, nullable=False),
        *[sa.Column(c, sa.Float) for c in values],
        sa.Column("uncertainty", sa.JSON, nullable=False),
        sa.Column("area_sdc_mm2", sa.Float),
        sa.Column("algorithm_version", sa.String(80)),
        sa.Column("model_version", sa.String(200)),
        sa.Column("parameters", sa.JSON, nullable=False),
        sa.Column("capture_sha256", sa.String(64)),
        sa.Column("document", sa.JSON, nullable=False),
        sa.UniqueConstraint("visit_id", "version", name="uq_measurements_visit_version"),
        **_AUTOINC,
    )
    sa.Table(
        "audit_log",
        md,
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("at", sa.DateTime, nullable=False),
        sa.Column("actor", sa.String(80), nullable=False),
        sa.Column("role", sa.String(20), nullable=False),
        sa.Column("action", sa.String(60), nullable=False),
        sa.Column("patient_id", sa.Integer),
        sa.Column("wound_id", sa.Integer),
        sa.Column("origin", sa.String(200), nullable=False),
        sa.Column("detail", sa.JSON, nullable=False),
        **_AUTOINC,
    )
    md.create_all(conn)
    _triggers_append_only(conn, "audit_log", deletes=True, message="audit_log is append-only")


def _m2_observations_and_history_index(conn: sa.Connection) -> None:
    """Clinician observations, the per-wound head direction, the history indexes, 64-character identifiers;
    measurement rows frozen."""
    md = sa.MetaData()
    sa.Table("visits", md, sa.Column("id", sa.Integer, primary_key=True))
    sa.Table(
        "observations",
        md,
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("visit_id", sa.Integer, sa.ForeignKey("visits.id"), nullable=False, index=True),
        sa.Column("created_at", sa.DateTime, nullable=False),
        sa.Column("created_by", sa.String(80), nullable=False),
        sa.Column("undermining", sa.JSON, nullable=False),
        sa.Column("tunnelling", sa.JSON, nullable=False),
        sa.Column("tissue", sa.JSON, nullable=False),
        sa.Column("exudate_amount", sa.String(20)),
        sa.Column("exudate_type", sa.String(20)),
        sa.Column("note", sa.Text),
        **_AUTOINC,
    )
    md.tables["observations"].create(conn)
    json_type = sa.JSON().compile(dialect=conn.dialect)
    conn.exec_driver_sql(f"ALTER TABLE wounds ADD COLUMN head_direction {json_type}")
    conn.exec_driver_sql("CREATE INDEX ix_visits_wound_time ON visits (wound_id, visited_at)")
    conn.exec_driver_sql("CREATE INDEX ix_measurements_visit_version ON measurements (visit_id, version)")
    if conn.dialect.name == "postgresql":  # the app's identifiers are up to 64 characters (SQLite ignores lengths)
        conn.exec_driver_sql("ALTER TABLE patients ALTER COLUMN pseudonym TYPE VARCHAR(64)")
        conn.exec_driver_sql("ALTER TABLE wounds ALTER COLUMN label TYPE VARCHAR(64)")
    _triggers_append_only(
        conn, "measurements", deletes=False, message="a measurement version is never changed: save a new version"
    )


def _m3_current_version(conn: sa.Connection) -> None:
    """An explicit current version per visit (``visits.current_measurement_id``, changed only with an audit row),
    and files that belong to one version of a capture (``capture_files.measurement_id``; NULL: the whole
    capture's, such as the raw frames), so every version of one sweep is in one capture.

    Existing visits get their highest-numbered version as the current one: what "current" meant before."""
    int_type = sa.Integer().compile(dialect=conn.dialect)
    conn.exec_driver_sql(
        f"ALTER TABLE visits ADD COLUMN current_measurement_id {int_type} REFERENCES measurements (id)"
    )
    conn.exec_driver_sql(f"ALTER TABLE capture_files ADD COLUMN measurement_id {int_type} REFERENCES measurements (id)")
    conn.exec_driver_sql("CREATE INDEX ix_capture_files_measurement ON capture_files (measurement_id)")
    conn.exec_driver_sql(
        "UPDATE visits SET current_measurement_id = (SELECT m.id FROM measurements m WHERE m.visit_id = visits.id "
        "ORDER BY m.version DESC LIMIT 1)"
    )


#: (version reached, description, step)
MIGRATIONS: list[tuple[int, str, Callable[[sa.Connection], None]]] = [
    (1, "first schema", _m1_first_schema),
    (2, "observations, head direction, history indexes, frozen measurements", _m2_observations_and_history_index),
    (3, "explicit current version per visit, files of one version", _m3_current_version),
]
LATEST = MIGRATIONS[-1][0]


def get_version(conn: sa.Connection) -> int:
    if conn.dialect.name == "sqlite":
        return int(conn.exec_driver_sql("PRAGMA user_version").scalar())
    if not sa.inspect(conn).has_table("woundview_schema"):
        return 0
    v = conn.exec_driver_sql("SELECT version FROM woundview_schema").scalar()
    return int(v or 0)


def _set_version(conn: sa.Connection, version: int) -> None:
    if conn.dialect.name == "sqlite":
        conn.exec_driver_sql(f"PRAGMA user_version = {int(version)}")
        return
    conn.exec_driver_sql("CREATE TABLE IF NOT EXISTS woundview_schema (version INTEGER NOT NULL)")
    conn.exec_driver_sql("DELETE FROM woundview_schema")
    conn.exec_driver_sql(f"INSERT INTO woundview_schema (version) VALUES ({int(version)})")


def backup_sqlite(db_path: Path, backup_dir: Path, version: int) -> Path:
    """A consistent copy of the SQLite database (the online backup API, WAL included)."""
    backup_dir.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    dest = backup_dir / f"{db_path.stem}-schema{version}-{stamp}.sqlite"
    src = sqlite3.connect(db_path)
    try:
        dst = sqlite3.connect(dest)
        try:
            src.backup(dst)
        finally:
            dst.close()
    finally:
        src.close()
    log.info("backed up %s to %s before migrating", db_path, dest)
    return dest


def _pg_dump() -> str | None:
    exe = shutil.which("pg_dump")
    if exe is None:  # Debian keeps the client tools of each version out of the PATH
        found = sorted(glob.glob("/usr/lib/postgresql/*/bin/pg_dump"))
        exe = found[-1] if found else None
    return exe


def backup_postgresql(url: sa.URL, backup_dir: Path, version: int) -> Path | None:
    """``pg_dump`` of the database into ``backup_dir``; None (with a warning) when pg_dump is not installed."""
    from ..errors import StoreError

    exe = _pg_dump()
    if exe is None:
        log.warning("pg_dump not found: migrating %s without a backup of our own", url.render_as_string())
        return None
    backup_dir.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    dest = backup_dir / f"{url.database}-schema{version}-{stamp}.sql"
    libpq = url.set(drivername="postgresql").render_as_string(hide_password=False)
    try:
        subprocess.run([exe, "--no-owner", "-f", str(dest), libpq], check=True, capture_output=True, timeout=3600)
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired, OSError) as exc:
        detail = getattr(exc, "stderr", b"") or b""
        raise StoreError(
            f"backup before migrating failed ({exe}: {detail.decode(errors='replace').strip() or exc}); "
            f"the database was not migrated"
        ) from exc
    log.info("backed up %s to %s before migrating", url.render_as_string(), dest)
    return dest


def migrate(engine: sa.Engine, *, target: int = LATEST, backup: Callable[[int], object] | None = None) -> list[int]:
    """Run the missing steps up to ``target``, each in its own transaction; return the versions reached.

    ``backup(current_version)`` is called once before the first step on a
    database that already holds a schema.
    """
    from ..errors import StoreError

    with engine.connect() as conn:
        current = get_version(conn)
        conn.rollback()
    if current > LATEST:
        raise StoreError(
            f"the database has schema version {current}, newer than this woundview knows "
            f"({LATEST}); update woundview instead of opening it with an old one"
        )
    reached: list[int] = []
    if current >= target:
        return reached
    if current > 0 and backup is not None:
        backup(current)
    for version, description, step in MIGRATIONS:
        if version <= current or version > target:
            continue
        with engine.connect().execution_options(woundview_write=True) as conn:
            with conn.begin():
                if conn.dialect.name == "postgresql":
                    conn.exec_driver_sql("SELECT pg_advisory_xact_lock(7201)")  # one migrating station at a time
                if get_version(conn) >= version:  # another station did it meanwhile
                    continue
                log.info("migrating the database to schema %d: %s", version, description)
                step(conn)
                _set_version(conn, version)
        reached.append(version)
    return reached
