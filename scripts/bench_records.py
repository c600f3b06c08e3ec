"""Benchmark: the history of one wound among N stored measurements (target: ≤ 100 ms for N = 10,000).

    python scripts/bench_records.py [--measurements 10000] [--visits-per-wound 10] [--database URL]

Fills a fresh store (a temporary data folder; or an empty PostgreSQL database
given by --database) with N measurement rows of realistic size — each row holds
its full measurements.json document — spread over N / visits-per-wound wounds,
then times ``Store.wound_history`` for random wounds: once right after opening
the store (first query) and then warm.  Prints the query plan on SQLite.
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import sys
import tempfile
import time
from datetime import datetime, timedelta
from pathlib import Path

import sqlalchemy as sa

from woundview.records import models as m
from woundview.records import open_store
from woundview.records.example import example_measurements


def fill(store, n_meas: int, per_wound: int, seed: int = 0) -> list[int]:
    rng = random.Random(seed)
    n_wounds = max(1, n_meas // per_wound)
    t0 = datetime(2023, 1, 1)
    wounds = []
    with store._write() as c:
        for w in range(n_wounds):
            pid = c.execute(m.patients.insert().values(pseudonym=f"P-B{w:07d}", created_at=t0)).inserted_primary_key[0]
            wid = c.execute(
                m.wounds.insert().values(
                    patient_id=pid, label="W1", body_site="left heel", clock_reference="heel", created_at=t0
                )
            ).inserted_primary_key[0]
            wounds.append(int(wid))
        visit_rows, meas_rows = [], []
        # visits interleaved across wounds (as a clinic records them), so one wound's rows are scattered
        order = [(wid, k) for k in range(per_wound) for wid in wounds]
        for i, (wid, k) in enumerate(order[:n_meas]):
            visit_rows.append({"wound_id": wid, "visited_at": t0 + timedelta(days=7 * k, minutes=i)})
        c.execute(m.visits.insert(), visit_rows)
        vids = [r[0] for r in c.execute(sa.select(m.visits.c.id).order_by(m.visits.c.id)).all()]
        for vid in vids:
            doc = example_measurements(rng.uniform(3, 20), rng.uniform(0.5, 8))
            meas_rows.append(
                {
                    "visit_id": vid,
                    "capture_id": None,
                    "version": 1,
                    "created_at": t0,
                    "created_by": "bench",
                    "reason": "measured",
                    "quality_status": "ok",
                    "quality_reasons": [],
                    **{k: doc[k] for k in m.VALUE_COLUMNS},
                    "uncertainty": doc["uncertainty"],
                    "area_sdc_mm2": doc["area_sdc_mm2"],
                    "algorithm_version": "0.1.0",
                    "model_version": "bench",
                    "parameters": {},
                    "capture_sha256": "0" * 64,
                    "document": doc,
                }
            )
        c.execute(m.measurements.insert(), meas_rows)
        # each visit's current version (schema 3), as the store's save sets it
        c.exec_driver_sql(
            "UPDATE visits SET current_measurement_id = (SELECT m.id FROM measurements m "
            "WHERE m.visit_id = visits.id ORDER BY m.version DESC LIMIT 1)"
        )
    return wounds


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--measurements", type=int, default=10_000)
    ap.add_argument("--visits-per-wound", type=int, default=10)
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--database", default=None, help="an empty PostgreSQL database URL (default: SQLite)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp)
        with open_store(data, args.database) as store:
            t = time.perf_counter()
            wounds = fill(store, args.measurements, args.visits_per_wound)
            fill_s = time.perf_counter() - t
            with store.engine.connect() as c:
                n = c.execute(sa.select(sa.func.count()).select_from(m.measurements)).scalar()
        rng = random.Random(1)
        with open_store(data, args.database) as store:  # a fresh process-like start: cold caches
            wid = rng.choice(wounds)
            t = time.perf_counter()
            h = store.wound_history(wid)
            first_ms = 1000 * (time.perf_counter() - t)
            times = []
            for _ in range(args.queries):
                wid = rng.choice(wounds)
                t = time.perf_counter()
                h = store.wound_history(wid)
                times.append(1000 * (time.perf_counter() - t))
            plan = ""
            if store.dialect == "sqlite":
                from sqlalchemy.dialects import sqlite

                q = (
                    sa.select(m.visits.c.id, m.measurements.c.area_mm2)
                    .join(m.measurements, m.measurements.c.visit_id == m.visits.c.id)
                    .where(m.visits.c.wound_id == wid)
                    .order_by(m.visits.c.visited_at, m.visits.c.id, m.measurements.c.version)
                )
                sql = str(q.compile(dialect=sqlite.dialect(), compile_kwargs={"literal_binds": True}))
                with store.engine.connect() as c:
                    plan = "\n".join("  " + r[3] for r in c.exec_driver_sql("EXPLAIN QUERY PLAN " + sql).all())
    times.sort()
    print(
        json.dumps(
            {
                "backend": "postgresql" if args.database else "sqlite",
                "measurements": n,
                "wounds": len(wounds),
                "points_per_history": len(h.points),
                "fill_s": round(fill_s, 2),
                "first_query_ms": round(first_ms, 2),
                "median_ms": round(statistics.median(times), 2),
                "p95_ms": round(times[int(0.95 * len(times)) - 1], 2),
                "max_ms": round(times[-1], 2),
                "target_ms": 100,
            },
            indent=2,
        )
    )
    if plan:
        print("query plan:\n" + plan, file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
