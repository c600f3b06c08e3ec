"""Benchmark: ``reanalyze`` throughput with 1 and 2 local workers, and the cluster's overhead per capture.

    python scripts/bench_reanalyze.py [--captures 8] [--frames 40] [--first-seed 3200] [--rounds 1] [--json FILE]

Renders ``--captures`` phantom family members, stores each with ``woundview store add`` (measured once), then, in
each round, interleaved on the same machine:

* **baseline**: every capture measured in one process (``run_measure`` as ``woundview measure`` runs it, the
  process already warm): the CPU the work itself needs;
* **1 worker**, **2 workers**: ``reanalyze --all`` of a fresh copy of the store (``--transfer shared``), the
  library call's wall time, cluster start included;
* **2 workers, send**: the same with ``--transfer send`` (the files sent with each job).

Reported: captures per minute for each, the 2-worker / 1-worker ratio of wall times (issue 15's target: ≥ 1.5 on
a 2-core machine), and the overhead per capture (target ≤ 0.2 s): the median over each worker's jobs after its
first of the job's own steps timed inside the worker (file checks, links or writes, keyframe images, packing the
output) plus the gap between the worker's consecutive results beyond the job's own time (the scheduler, the
transfers, the client storing); the cluster's start-up (to the first job's start) separately.  The worker's time
against the baseline's is printed too, but the baseline's own noise (±15 % between rounds here) swamps it.  Not a test: noisy machines make single runs wrong; run with ``--rounds 2`` or more and say whether the
machine was quiet.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _wv(*args) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [sys.executable, "-m", "woundview", *map(str, args)], capture_output=True, text=True, env=env, cwd=ROOT
    )


def _baseline(caps: list[Path]) -> list[float]:
    """Seconds to measure each capture in this (warm) process as ``woundview measure`` does: read, measure, write."""
    from woundview.pipeline.measure import run_measure
    from woundview.pipeline.options import MeasureOptions
    from woundview.sources import read_capture

    cfg = MeasureOptions().config()
    run_measure(read_capture(str(caps[0])), cfg)  # warm: imports, the model's first session
    out = []
    with tempfile.TemporaryDirectory(prefix="bench-baseline-") as tmp:
        for i, c in enumerate(caps):
            t0 = time.perf_counter()
            run_measure(read_capture(str(c)), cfg).write(Path(tmp) / str(i))
            out.append(time.perf_counter() - t0)
    return out


def _reanalyze(store: Path, workers: int, transfer: str) -> dict:
    """One ``reanalyze --all`` of a copy of ``store``: wall seconds; per job its capture, its time inside the
    worker, and when its result was stored."""
    from woundview.reanalysis import Selection, reanalyze
    from woundview.records import open_store

    with tempfile.TemporaryDirectory(prefix="bench-reanalyze-") as tmp:
        data = Path(tmp) / "data"
        shutil.copytree(store, data)
        events = []

        def progress(e):
            events.append((time.perf_counter(), e))

        t0 = time.perf_counter()
        with open_store(data, verify="exists") as st:
            rep = reanalyze(st, Selection(all=True), workers=workers, transfer=transfer, progress=progress)
        wall = time.perf_counter() - t0
    assert not rep.failed, [o.message for o in rep.failed]
    t_plan = next(t for t, e in events if e["event"] == "plan")
    done = {e["key"]: t for t, e in events if e["event"] == "job"}
    jobs = [
        {
            "capture_id": o.job.capture_id,
            "worker": o.worker,
            "seconds": o.seconds,
            "phases": o.phases,
            "done_s": done[o.job.key] - t_plan,
        }
        for o in rep.stored
    ]
    return {
        "workers": workers,
        "transfer": transfer,
        "wall_s": wall,
        "plan_to_end_s": wall - (t_plan - t0),
        "jobs": jobs,
    }


def _breakdown(run: dict, base: list[float]) -> dict:
    """Per capture (each worker's jobs after its first): the time inside the worker beyond the baseline (file
    checks, the job's folder, keyframe images, the output's bytes), and the gap between a worker's consecutive
    results beyond its job's own time (the scheduler, the transfers, the client storing the previous result)."""
    import statistics

    by_worker: dict[str, list[dict]] = {}
    for j in sorted(run["jobs"], key=lambda j: j["done_s"]):
        by_worker.setdefault(j["worker"], []).append(j)
    inside, added, gap, first = [], [], [], []
    for js in by_worker.values():
        first.append(js[0]["done_s"] - js[0]["seconds"])  # cluster start and warm-up, to the first job's start
        for a, b in zip(js, js[1:]):
            inside.append(b["seconds"] - base[b["capture_id"] - 1])
            ph = b["phases"] or {}
            added.append(ph.get("files_s", 0.0) + ph.get("pack_s", 0.0))
            gap.append((b["done_s"] - a["done_s"]) - b["seconds"])
    return {
        "startup_s": statistics.median(first),
        "inside_vs_baseline_median_s": statistics.median(inside),
        "added_in_worker_median_s": statistics.median(added),
        "gap_median_s": statistics.median(gap),
        "overhead_per_capture_s": statistics.median(added) + statistics.median(gap),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--captures", type=int, default=8)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--first-seed", type=int, default=3200)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--work", type=Path, default=None, help="Keep the captures and store here (default: temporary).")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    from woundview.phantom.output import write_member

    work = a.work or Path(tempfile.mkdtemp(prefix="bench-reanalyze-"))
    caps = []
    for i in range(a.captures):
        out = work / f"cap{i}"
        if not (out / "camera_intrinsic.json").is_file():
            write_member(out, a.first_seed + i, frames=a.frames)
        caps.append(out)
    store = work / "store"
    if not (store / "woundview.sqlite").is_file():
        for i, c in enumerate(caps):
            r = _wv("store", "add", c, "--patient", f"B-{i:03d}", "--wound", "W1", "--data", store)
            if "stored:" not in r.stdout:
                sys.exit(f"store add {c}: {r.stderr}")
    rounds = []
    n = a.captures
    for k in range(a.rounds):
        base = _baseline(caps)
        row = {"baseline_s": base}
        for workers, transfer in ((1, "shared"), (2, "shared"), (2, "send")):
            run = _reanalyze(store, workers, transfer)
            run["breakdown"] = _breakdown(run, base)
            row[f"w{workers}_{transfer}"] = run
        rounds.append(row)
        b, w1, w2, w2s = sum(base), row["w1_shared"], row["w2_shared"], row["w2_send"]
        print(
            f"round {k + 1}: baseline {b:.1f} s ({60 * n / b:.1f}/min) · 1 worker {w1['wall_s']:.1f} s "
            f"({60 * n / w1['wall_s']:.1f}/min) · 2 workers {w2['wall_s']:.1f} s ({60 * n / w2['wall_s']:.1f}/min)"
            f" · 2 workers, send {w2s['wall_s']:.1f} s ({60 * n / w2s['wall_s']:.1f}/min)",
            flush=True,
        )
        for name in ("w1_shared", "w2_shared", "w2_send"):
            d = row[name]["breakdown"]
            print(
                f"  {name}: start-up {d['startup_s']:.2f} s; per capture: the job's own steps in the worker "
                f"(checks, links or writes, keyframe images, packing) {d['added_in_worker_median_s']:.3f} s, "
                f"between results {d['gap_median_s']:+.3f} s → overhead {d['overhead_per_capture_s']:+.3f} s "
                f"(worker time − baseline: {d['inside_vs_baseline_median_s']:+.3f} s, noisy)",
                flush=True,
            )
        print(
            f"  ratio 2/1 workers: {w1['wall_s'] / w2['wall_s']:.2f} (from the plan on: "
            f"{w1['plan_to_end_s'] / w2['plan_to_end_s']:.2f})",
            flush=True,
        )
    doc = {
        "captures": a.captures,
        "frames": a.frames,
        "first_seed": a.first_seed,
        "cpu_count": os.cpu_count(),
        "rounds": rounds,
    }
    if a.json:
        a.json.write_text(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
