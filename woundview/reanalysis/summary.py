"""Old versions against their re-analyses: the tables a re-analysis writes (``summary.json``, ``summary.csv``).

Per number (``MEASUREMENT_KEYS``): how many pairs were compared, how many changed status (and from what to what),
how many gained or lost a value, and the distribution of the relative change (new − old) / |old| over the pairs
with both values.  Per capture: the area of each pair against the old version's smallest detectable change
(``area_sdc_mm2``): a re-analysis that moves an area by more than that would change what a clinician reads off
the wound's history.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from ..io import write_json
from ..types import MEASUREMENT_KEYS

SCHEMA = "woundview/reanalysis-summary/1"


def status_of(doc: dict, key: str) -> str:
    q = doc.get("quality") if isinstance(doc.get("quality"), dict) else {}
    bm = q.get("by_measure") if isinstance(q.get("by_measure"), dict) else {}
    s = (bm.get(key) or {}).get("status") if isinstance(bm.get(key), dict) else None
    return s or q.get("status") or "rejected"


def pair_row(old: dict, new: dict) -> dict[str, Any]:
    """One CSV row: ids, each number old/new/relative change/statuses, the area's move against its SDC."""
    od, nd = old["document"], new["document"]
    row: dict[str, Any] = {
        "visit_id": old["visit_id"],
        "capture_id": old["capture_id"],
        "old_measurement_id": old["id"],
        "old_version": old["version"],
        "new_measurement_id": new["id"],
        "new_version": new["version"],
        "old_status": od["quality"]["status"],
        "new_status": nd["quality"]["status"],
    }
    for k in MEASUREMENT_KEYS:
        a, b = od.get(k), nd.get(k)
        row[f"{k}_old"], row[f"{k}_new"] = a, b
        row[f"{k}_rel_change"] = None if a is None or b is None or a == 0 else (b - a) / abs(a)
        row[f"{k}_status_old"], row[f"{k}_status_new"] = status_of(od, k), status_of(nd, k)
    sdc = od.get("area_sdc_mm2")
    a, b = od.get("area_mm2"), nd.get("area_mm2")
    row["area_sdc_mm2"] = sdc
    row["area_moved_beyond_sdc"] = None if a is None or b is None or sdc is None else bool(abs(b - a) > sdc)
    return row


def _dist(x: list[float]) -> dict[str, Any]:
    if not x:
        return {"n": 0}
    v = np.asarray(x, float)
    q = np.percentile(v, [5, 25, 50, 75, 95])
    return {
        "n": int(v.size),
        "mean": float(v.mean()),
        "mean_abs": float(np.abs(v).mean()),
        "min": float(v.min()),
        "p5": float(q[0]),
        "p25": float(q[1]),
        "median": float(q[2]),
        "p75": float(q[3]),
        "p95": float(q[4]),
        "max": float(v.max()),
        "p95_abs": float(np.percentile(np.abs(v), 95)),
        "max_abs": float(np.abs(v).max()),
        "identical": int(np.count_nonzero(v == 0.0)),
    }


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    numbers = {}
    for k in MEASUREMENT_KEYS:
        changes: dict[str, int] = {}
        rel, gained, lost, from_zero = [], 0, 0, 0
        for r in rows:
            so, sn = r[f"{k}_status_old"], r[f"{k}_status_new"]
            if so != sn:
                changes[f"{so}->{sn}"] = changes.get(f"{so}->{sn}", 0) + 1
            a, b = r[f"{k}_old"], r[f"{k}_new"]
            gained += a is None and b is not None
            lost += a is not None and b is None
            from_zero += a == 0 and b is not None  # no relative change from 0: counted apart
            if r[f"{k}_rel_change"] is not None and math.isfinite(r[f"{k}_rel_change"]):
                rel.append(r[f"{k}_rel_change"])
        numbers[k] = {
            "compared": len(rows),
            "status_changed": sum(changes.values()),
            "status_changes": changes,
            "value_gained": gained,
            "value_lost": lost,
            "from_zero": from_zero,
            "relative_change": _dist(rel),
        }
    moved = [
        {
            "capture_id": r["capture_id"],
            "visit_id": r["visit_id"],
            "old_version": r["old_version"],
            "new_version": r["new_version"],
            "area_old_mm2": r["area_mm2_old"],
            "area_new_mm2": r["area_mm2_new"],
            "change_mm2": r["area_mm2_new"] - r["area_mm2_old"],
            "area_sdc_mm2": r["area_sdc_mm2"],
        }
        for r in rows
        if r["area_moved_beyond_sdc"]
    ]
    overall: dict[str, int] = {}
    for r in rows:
        if r["old_status"] != r["new_status"]:
            key = f"{r['old_status']}->{r['new_status']}"
            overall[key] = overall.get(key, 0) + 1
    return {"pairs": len(rows), "overall_status_changes": overall, "numbers": numbers, "area_moved_beyond_sdc": moved}


def csv_text(rows: Iterable[dict[str, Any]]) -> str:
    rows = list(rows)
    buf = io.StringIO()
    if not rows:
        return ""
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: "" if v is None else v for k, v in r.items()})
    return buf.getvalue()


def write_summary(out_dir: Path, header: dict[str, Any], rows: list[dict[str, Any]]) -> tuple[Path, Path]:
    """``summary.json`` (header, the per-number tables, the pairs) and ``summary.csv`` (one row per pair)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = {"schema": SCHEMA, **header, **summarize(rows), "rows": rows}
    j, c = out_dir / "summary.json", out_dir / "summary.csv"
    write_json(j, doc)
    c.write_text(csv_text(rows))
    return j, c
