"""Benchmark: ``reanalyze`` throughput with 1 and 2 local workers, and the cluster's overhead per capture.

    python scripts/bench_reanalyze.py [--captures 8] [--frames 40] [--first-seed 3200] [--rounds 1] [--json FILE]

Renders ``--captures`` phantom family members, stores each with ``woundview store add`` (measured once), then, in
each round, interleaved on the same machine:

* **baseline**: every capture measured in one process (``run_measure`` as ``woundview measure`` runs it, the
  process already warm): the CPU the work itself needs;
* **1 worker**, **2 workers**: ``reanalyze --all`` of a fresh copy of the store (``--transfer shared``), the
  command's own wall time, cluster start included, and without it (from the first job submitted);
* **2 workers, send**: the same with ``--transfer send`` (the files sent with each job).

Reported: captures per minute for each, the 2-worker / 1-worker ratio (issue 15's target: ≥ 1.5 on a 2-core
machine), and the overhead per capture of the cluster = (1-worker wall without start-up − baseline) / N (target
≤ 0.2 s).  Not a test: noisy machines make single runs wrong; run with ``--rounds 2`` or more and say whether the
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
    return subprocess.run([sys.executable, "-m", "woundview", *map(str, args)], capture_output=True, text=True,
                          env=env, cwd=ROOT)


def _baseline(caps: list[Path]) -> float:
    """Seconds to measure every capture in this (warm) process."""
    from woundview.pipeline.options import MeasureOptions
    from woundview.pipeline.measure import run_measure
    from woundview.sources import read_capture

    cfg = MeasureOptions().config()
    run_measure(read_capture(str(caps[0])), cfg)       # warm: imports, the model's session
    t0 = time.perf_counter()
    for c in caps:
        run_measure(read_capture(str(c)), cfg)
    return time.perf_counter() - t0


def _reanalyze(store: Path, workers: int, transfer: str) -> dict:
    """One ``reanalyze --all`` of a copy of ``store``: wall seconds, start-up seconds (to the first job)."""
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
    jobs = [t for t, e in events if e["event"] == "job"]
    seconds = [o.seconds for o in rep.stored if o.seconds is not None]
    # the cluster's start: from the plan to the first job's end minus that job's own compute time
    t_plan = next(t for t, e in events if e["event"] == "plan")
    startup = (jobs[0] - t_plan) - (seconds[0] if seconds else 0.0)
    return {"workers": workers, "transfer": transfer, "wall_s": wall, "startup_s": startup,
            "after_startup_s": wall - startup, "stored": len(rep.stored), "job_seconds_sum": sum(seconds)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--captures", type=int, default=8)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--first-seed", type=int, default=3200)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--work", type=Path, default=None, help="Keep the captures and store here (default: temporary).")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    from woundview.phantom.family import write_member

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
    for k in range(a.rounds):
        row = {"baseline_s": _baseline(caps)}
        for workers, transfer in ((1, "shared"), (2, "shared"), (2, "send")):
            row[f"w{workers}_{transfer}"] = _reanalyze(store, workers, transfer)
        rounds.append(row)
        n = a.captures
        b, w1, w2, w2s = row["baseline_s"], row["w1_shared"], row["w2_shared"], row["w2_send"]
        print(f"round {k + 1}: baseline {b:.1f} s ({60 * n / b:.1f}/min) · 1 worker {w1['wall_s']:.1f} s "
              f"({60 * n / w1['wall_s']:.1f}/min; start {w1['startup_s']:.1f} s) · 2 workers {w2['wall_s']:.1f} s "
              f"({60 * n / w2['wall_s']:.1f}/min) · 2 workers send {w2s['wall_s']:.1f} s")
        print(f"  ratio 2/1 workers: {w1['wall_s'] / w2['wall_s']:.2f} (without start-up "
              f"{w1['after_startup_s'] / w2['after_startup_s']:.2f}); overhead per capture "
              f"{(w1['after_startup_s'] - b) / n:+.3f} s (1 worker, start-up excluded), "
              f"{(w1['wall_s'] - b) / n:+.3f} s (included)")
    doc = {"captures": a.captures, "frames": a.frames, "first_seed": a.first_seed, "cpu_count": os.cpu_count(),
           "rounds": rounds}
    if a.json:
        a.json.write_text(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
