"""What the `woundview` command imports at start-up: SciPy without its docstring formatting (woundview._scipy, in the
command's processes only), tqdm only for a drawn bar."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import woundview.cli, numpy as np
import scipy._lib._array_api as a
from scipy.special import ndtri
from scipy.spatial import cKDTree
from scipy.sparse.csgraph import connected_components
from scipy import sparse
print(type(a.FunctionDoc).__name__ if not isinstance(a.FunctionDoc, type) else a.FunctionDoc.__name__)
print(repr(float(ndtri(0.975))))
d, i = cKDTree(np.array([[0.0, 0, 0], [1, 0, 0], [0, 3, 0]])).query([[0.9, 0, 0]])
print(int(i[0]), repr(float(d[0])))
n, _ = connected_components(sparse.csr_matrix(np.array([[0, 1, 0], [1, 0, 0], [0, 0, 0]])))
print(n)
print("Notes" in (ndtri.__doc__ or "") or "ndtri" in (ndtri.__doc__ or ""))
"""


def _run(env_extra):
    env = dict(os.environ, PYTHONPATH=str(ROOT), **env_extra)
    r = subprocess.run([sys.executable, "-c", PROBE], env=env, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout.split()


def test_a_library_import_leaves_scipy_as_it_is():
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            "import woundview, woundview.pipeline.measure, scipy._lib._array_api as a; print(a.FunctionDoc.__name__)",
        ],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["FunctionDoc"]  # SciPy's own: only the command's processes spare the docstrings


def test_scipy_without_docstring_formatting_gives_scipys_answers():
    fast = _run({})
    plain = _run({"WOUNDVIEW_SCIPY_DOCS": "1"})
    assert fast[0] == "_PlainDoc"  # in force
    assert plain[0] != "_PlainDoc"  # and off on request: SciPy's own
    assert abs(float(fast[1]) - 1.959963984540054) < 1e-12  # the normal quantile, as SciPy computes it
    assert fast[1:] == plain[1:]  # the same answers either way, docstrings still there
    assert fast[2:4] == ["1", "0.09999999999999998"] and fast[4] == "2"


def test_cli_progress_imports_tqdm_only_for_a_bar_it_draws():
    probe = (
        "import sys; from woundview.cli._common import Progress\n"
        "with Progress('x', enabled=False) as p: p('step', 0.5)\n"
        "print('tqdm' in sys.modules)\n"
        "with Progress('x', enabled=True) as p: p('step', 0.5)\n"
        "print('tqdm' in sys.modules)\n"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", probe], env=env, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["False", "True"]
    assert "step" in r.stderr  # the drawn bar shows the message
