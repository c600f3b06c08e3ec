"""Identical inputs give identical measurements: twice in one process and in two processes — and the
whole chain, capture to measurements.json, in fresh processes with 1 or 2 threads beside a busy neighbour.

The reconstruction is kept out (the analytic skin mesh and exact poses of test_measure_transfer):
Open3D's multithreaded odometry is not bit-reproducible (see docs/measurements.md, "Determinism"),
and these tests pin that transfer + measurement add no variation of their own.  The grid mesh seen
square-on puts many lifted points at exactly equal distances from a vertex, so K-NN ties are exercised.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from _plane_scene import measure_plane_scene

HERE = Path(__file__).resolve().parent


def test_two_runs_in_one_process_are_identical():
    a, b = measure_plane_scene(), measure_plane_scene()
    assert a["quality"]["status"] == "ok"
    assert a == b


def test_two_processes_with_different_hash_seeds_agree():
    code = "import json; from _plane_scene import measure_plane_scene; print(json.dumps(measure_plane_scene()))"
    outs = []
    for seed in ("1", "12345"):
        env = dict(os.environ, PYTHONHASHSEED=seed, PYTHONPATH=os.pathsep.join([str(HERE), str(HERE.parent)]))
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=HERE, timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        outs.append(json.loads(r.stdout.strip().splitlines()[-1]))
    assert outs[0] == outs[1]
    here = measure_plane_scene()
    assert here["area_mm2"] == outs[0]["area_mm2"] and np.array_equal(here["boundary"], outs[0]["boundary"])


def _numbers(d):
    """measurements.json without what may differ run to run by design (timings)."""
    d = dict(d)
    d.pop("timings_s", None)
    return d


def test_measure_is_bit_identical_across_processes_thread_counts_and_a_busy_neighbour(phantom_pis4, tmp_path):
    """The whole chain (odometry, fusion, meshing, the segmentation model, transfer, measurement):
    two fresh ``measure`` processes, one with OMP_NUM_THREADS=1 and one with 2, run side by side with a
    CPU-burning neighbour, give the same measurements.json at full precision."""
    burn = subprocess.Popen(
        [sys.executable, "-c", "import os, time\nos.nice(5)\nt=time.time()\nwhile time.time()-t<30: pass"]
    )  # a neighbour burning a core for the first 30 s
    try:
        procs = []
        for threads in ("1", "2"):
            env = dict(os.environ, OMP_NUM_THREADS=threads, PYTHONHASHSEED=threads)
            out = tmp_path / f"m{threads}"
            procs.append(
                (
                    out,
                    subprocess.Popen(
                        [sys.executable, "-m", "woundview", "measure", str(phantom_pis4), "--out", str(out)],
                        env=env,
                        stdout=subprocess.DEVNULL,
                        stderr=subprocess.PIPE,
                        text=True,
                    ),
                )
            )
        results = []
        for out, p in procs:
            _, err = p.communicate(timeout=600)
            assert p.returncode == 0, err[-2000:]
            results.append(json.loads((out / "measurements.json").read_text()))
    finally:
        burn.kill()
        burn.wait()
    a, b = (_numbers(r) for r in results)
    assert a["area_mm2"] is not None
    assert a == b
    assert (tmp_path / "m1" / "poses.txt").read_text() == (tmp_path / "m2" / "poses.txt").read_text()
