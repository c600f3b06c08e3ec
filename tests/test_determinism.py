"""determinism.run_pinned: Open3D's work on a thread of its own, under the 4 kB mmap threshold, then back."""

from __future__ import annotations

import os
import threading

import pytest

from woundview import determinism


@pytest.mark.skipif(not determinism.pin_allocation(), reason="not glibc: the allocation is not pinned")
def test_run_pinned_runs_on_its_own_thread_under_the_pin_and_restores_it():
    seen = {}

    def work(x, *, y):
        seen["thread"] = threading.get_ident()
        seen["threshold"] = determinism._current
        seen["nested"] = determinism.run_pinned(lambda: threading.get_ident())  # inside: simply called
        return x + y

    assert determinism._current == determinism.RELAXED_THRESHOLD_BYTES
    assert determinism.run_pinned(work, 2, y=3) == 5
    assert seen["thread"] != threading.get_ident() and seen["nested"] == seen["thread"]
    assert seen["threshold"] == int(os.environ.get("WOUNDVIEW_MMAP_THRESHOLD", determinism.MMAP_THRESHOLD_BYTES))
    assert determinism._current == determinism.RELAXED_THRESHOLD_BYTES
    first = seen["thread"]
    determinism.run_pinned(work, 0, y=0)
    assert seen["thread"] == first  # one long-lived thread: its malloc arena holds nothing else

    def fails():
        raise ValueError("inside")

    with pytest.raises(ValueError, match="inside"):
        determinism.run_pinned(fails)
    assert determinism._current == determinism.RELAXED_THRESHOLD_BYTES
