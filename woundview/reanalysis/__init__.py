"""Re-analysing the archive: stored captures measured again by a newer pipeline, on a Dask cluster.

:mod:`.jobs` reads what to run from the store, :mod:`.task` is what a worker runs, :mod:`.run` drives the cluster
and stores each result as a new version, :mod:`.summary` compares old and new, :mod:`.fingerprint` names the
pipeline.  Dask is imported only when a run starts a cluster (``woundview --help`` and ``measure`` never load it).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .fingerprint import Fingerprint, pipeline_fingerprint
from .jobs import Job, Plan, Selection, parse_since, plan_reanalysis
from .run import ClusterError, Outcome, RunReport, reanalyze
from .summary import pair_row, summarize, write_summary

__all__ = [
    "Fingerprint",
    "pipeline_fingerprint",
    "Job",
    "Plan",
    "Selection",
    "parse_since",
    "plan_reanalysis",
    "ClusterError",
    "Outcome",
    "RunReport",
    "reanalyze",
    "pair_row",
    "summarize",
    "write_summary",
    "run_rows",
    "write_run_summary",
]


def run_rows(store, report: RunReport) -> list[dict[str, Any]]:
    """One row per (source version, its re-analysis under this fingerprint): stored now or by an earlier run."""
    pairs = list(report.plan.done) + [(o.job.measurement_id, o.new_measurement_id) for o in report.stored]
    return [pair_row(store.measurement(old), store.measurement(new)) for old, new in sorted(pairs)]


def write_run_summary(store, report: RunReport, out_dir: str | Path) -> tuple[dict, tuple[Path, Path]]:
    rows = run_rows(store, report)
    header = {
        "fingerprint": report.fingerprint.to_json(),
        "selection": report.selection,
        "cluster": report.cluster,
        "wall_s": round(report.wall_s, 3),
        "stored": len(report.stored),
        "skipped": len(report.plan.done),
        "failed": len(report.failed),
        "interrupted": report.interrupted,
        "failures": [
            {
                "capture_id": o.job.capture_id,
                "visit_id": o.job.visit_id,
                "measurement_id": o.job.measurement_id,
                "reason": o.message,
            }
            for o in report.failed
        ],
        "not_reanalysable": [{"measurement_id": mid, "reason": why} for mid, why in report.plan.not_sources],
    }
    out_dir = Path(out_dir)
    paths = write_summary(out_dir, header, rows)
    _private_if_inside(store.data_dir, out_dir, paths)
    doc = {**header, **summarize(rows)}
    return doc, paths


def _private_if_inside(data_dir, out_dir: Path, paths) -> None:
    """A summary written into the data folder takes the store's modes (as everything there does)."""
    from ..records.perms import apply_to_new

    root, out = Path(data_dir).resolve(), out_dir.resolve()
    if root not in out.parents:
        return
    p = out
    while p != root:
        apply_to_new(p, is_dir=True)
        p = p.parent
    for f in paths:
        apply_to_new(f, is_dir=False)
