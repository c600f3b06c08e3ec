"""Migrating a store of the first schema (a frozen fixture) to the current one."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest
import sqlalchemy as sa

from woundview.records import models, open_store
from woundview.records.migrations import LATEST, MIGRATIONS, get_version, migrate

FIXTURE = Path(__file__).parent / "data" / "records_schema1.sql"


def _load_fixture(data: Path) -> Path:
    data.mkdir(parents=True)
    db = data / "woundview.sqlite"
    con = sqlite3.connect(db)
    con.executescript(FIXTURE.read_text())
    con.close()
    return db


def test_fixture_is_schema_one():
    con = sqlite3.connect(":memory:")
    con.executescript(FIXTURE.read_text())
    assert con.execute("PRAGMA user_version").fetchone()[0] == 1
    assert "observations" not in {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}


def test_migrate_first_schema_keeps_data_and_backs_up(tmp_path):
    data = tmp_path / "data"
    _load_fixture(data)
    with open_store(data) as s:
        assert s.schema_version() == LATEST
        backups = list((data / "backups").glob("woundview-schema1-*.sqlite"))
        assert len(backups) == 1
        old = sqlite3.connect(backups[0])
        assert old.execute("PRAGMA user_version").fetchone()[0] == 1
        assert old.execute("SELECT count(*) FROM measurements").fetchone()[0] == 2
        old.close()
        # the old rows are there and usable through the new schema
        assert s.patient(1)["pseudonym"] == "P-FIXTURE1"
        h = s.wound_history(1)
        assert [p.area_mm2 for p in h.points] == [342.4, 150.0]
        assert h.points[1].par_pct == pytest.approx(100 * (342.4 - 150.0) / 342.4)
        assert h.rules[0].status == "met"
        # schema 3: each visit's current version is the highest-numbered one it had (what "current" meant)
        for v in (1, 2):
            cur = s.current_measurement(v)
            assert cur["version"] == max(r["version"] for r in s.measurement_versions(v))
        # what schema 2 added works
        s.add_observation(1, tunnelling=[{"depth_mm": 12, "clock": 3}])
        with pytest.raises(sa.exc.DBAPIError, match="never changed"):
            with s.engine.begin() as c:
                c.execute(models.measurements.update().values(area_mm2=0.0))
        with pytest.raises(sa.exc.DBAPIError, match="append-only"):
            with s.engine.begin() as c:
                c.execute(models.audit_log.delete())
        insp = sa.inspect(s.engine)
        for table in models.metadata.sorted_tables:
            assert {c["name"] for c in insp.get_columns(table.name)} == {c.name for c in table.columns}
        assert "ix_visits_wound_time" in {i["name"] for i in insp.get_indexes("visits")}
        # a new patient does not get a deleted or reused id
        pid = s.create_patient()
        assert pid == 2
    with open_store(data) as s:  # reopening does not migrate (or back up) again
        assert len(list((data / "backups").glob("*.sqlite"))) == 1


def test_failed_step_rolls_back_whole_step(tmp_path, monkeypatch):
    data = tmp_path / "data"
    db = _load_fixture(data)
    engine = open_store.__globals__["_make_engine"](data, None)

    def broken(conn):
        conn.exec_driver_sql("CREATE TABLE half_done (x INTEGER)")
        raise RuntimeError("power cut in the middle of a migration")

    monkeypatch.setattr("woundview.records.migrations.MIGRATIONS", [MIGRATIONS[0], (2, "broken", broken)])
    with pytest.raises(RuntimeError):
        migrate(engine, target=2)
    engine.dispose()
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA user_version").fetchone()[0] == 1
    assert "half_done" not in {r[0] for r in con.execute("SELECT name FROM sqlite_master")}
    con.close()


def test_fresh_store_equals_migrated_store(tmp_path):
    data = tmp_path / "old"
    _load_fixture(data)
    with open_store(data) as a, open_store(tmp_path / "new") as b:

        def schema(s):
            with s.engine.connect() as c:
                rows = c.exec_driver_sql(
                    "SELECT type, name, tbl_name FROM sqlite_master WHERE name NOT LIKE 'sqlite_%' ORDER BY name"
                ).all()
                return rows, get_version(c)

        assert schema(a) == schema(b)
