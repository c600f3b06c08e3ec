"""Bit-identical results: what the process must pin before Open3D runs.

Measured (docs/measurements.md, "Determinism"): Open3D's image pyramid and
Gaussian filter (Intel IPP inside ``rgbd_odometry_multi_scale``) give results
that differ in the last bits with the *address alignment* of their buffers,
and glibc's malloc hands out large buffers at an alignment that changes from
call to call: it serves them with ``mmap`` (page-aligned) until a freed one
raises its dynamic threshold, then from the heap (16-byte aligned).  The same
odometry pair solved four times in one process gave 2–4 different poses
(~0.5 µm apart); the mesh, and so every number, followed.  Fixing the mmap
threshold (``mallopt(M_MMAP_THRESHOLD)``) switches the dynamic threshold off:
every buffer above it is then mmapped, at the same alignment each time, and
the pair gave one pose in every call, in every process.

Thread counts matter separately: the odometry runs on one thread
(``registration.tracking._Odometry.solve``) and the mesher's banded solve on one BLAS
thread (``meshing.bspline.one_blas_thread``).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import sys
import threading

log = logging.getLogger(__name__)

__all__ = [
    "pin_allocation",
    "pinned_allocation",
    "relaxed_allocation",
    "MMAP_THRESHOLD_BYTES",
    "RELAXED_THRESHOLD_BYTES",
    "run_pinned",
    "blind_left_border",
]

#: inside :func:`pinned_allocation`, buffers at least this large are mmapped (page-aligned).  At 64 kB the
#: quarter-resolution tracking's pyramid levels (80x60 float: 19 kB) still came from the heap:
#: tests/test_reconstruct.py failed its in-process determinism test in 2 of 8 runs (poses 3e-6 apart); at 4 kB it
#: passed 8 of 8
MMAP_THRESHOLD_BYTES = 4 * 1024
#: everywhere else: a fixed threshold (glibc's dynamic one is off once any is set) high enough that numpy's
#: working arrays come from the heap, and a trim threshold as high, so that freed heap is reused rather than
#: returned to the system and faulted in again
RELAXED_THRESHOLD_BYTES = 32 * 2**20
_M_TRIM_THRESHOLD = -1  # glibc's mallopt parameter numbers
_M_MMAP_THRESHOLD = -3
_done = False
_libc = None
_current = None  # the mmap threshold in force (bytes), once set


def _pinned_bytes() -> int:
    return int(os.environ.get("WOUNDVIEW_MMAP_THRESHOLD", MMAP_THRESHOLD_BYTES))


def _set_threshold(n: int) -> None:
    global _current
    _libc.mallopt(_M_MMAP_THRESHOLD, int(n))
    _current = int(n)


def pin_allocation() -> bool:
    """Take glibc's mmap threshold off its dynamic setting once per process (True when done; a no-op off glibc).

    Called at ``import woundview``.  What gives bit-identical results is the alignment of Open3D's image
    buffers (module docstring), so the 4 kB threshold that fixes it is set only around Open3D's work
    (:func:`pinned_allocation`); elsewhere the threshold is fixed at ``RELAXED_THRESHOLD_BYTES``.  With 4 kB
    everywhere every numpy array over a page was fresh zeroed pages: measured on ``measure`` of the 40-frame
    pis4 phantom, 0.72 M page faults and 2.5 s system CPU of 13 s (docs/reconstruction.md, "Speed").

    ``WOUNDVIEW_MALLOC_PINNED=0`` leaves malloc alone (results may then differ in the last bits);
    ``WOUNDVIEW_MMAP_THRESHOLD=BYTES`` sets another pinned threshold (how the 4 kB choice was measured).
    """
    global _done, _libc
    if _done:
        return True
    if os.environ.get("WOUNDVIEW_MALLOC_PINNED", "1") == "0" or not sys.platform.startswith("linux"):
        return False
    try:
        _libc = ctypes.CDLL("libc.so.6")
        ok = bool(_libc.mallopt(_M_MMAP_THRESHOLD, RELAXED_THRESHOLD_BYTES))
        if ok:
            _libc.mallopt(_M_TRIM_THRESHOLD, RELAXED_THRESHOLD_BYTES)
    except (OSError, AttributeError):  # not glibc
        log.debug("mallopt unavailable: allocation alignment not pinned")
        return False
    global _current
    _current = RELAXED_THRESHOLD_BYTES
    _done = ok
    return ok


_lock = threading.Lock()
_executor = None
_worker_ident = None


def pinned_allocation():
    """Inside, glibc's mmap threshold is ``MMAP_THRESHOLD_BYTES`` (the previous one is restored after).

    Only :func:`run_pinned` should need it: on its own it does not make allocations reproducible, since glibc
    serves a request above the threshold from a free heap chunk that fits before it maps new pages — the
    heap of a thread that ran relaxed code holds many (measured: four ``run_measure`` in one process with the
    pin held only around the odometry gave four different pose sets).
    """
    return _threshold(_pinned_bytes())


@contextlib.contextmanager
def _threshold(n: int):
    if not _done:
        yield
        return
    before = _current
    _set_threshold(n)
    try:
        yield
    finally:
        _set_threshold(before)


def relaxed_allocation(threshold_bytes: int = RELAXED_THRESHOLD_BYTES):
    """Kept for callers from before the pin was narrowed: heap allocation is the default now (a no-op there).

    (Measured when the pin was process-wide, on a 300-iteration DiGS fit (torch, one thread): 56 s CPU (30 s
    of it system time, 10.9 M page faults) pinned against 19 s relaxed, the same mesh to the last bit.)
    It sets nothing: another thread's :func:`run_pinned` may hold the pin meanwhile.
    """
    return contextlib.nullcontext()


def run_pinned(fn, /, *args, **kwargs):
    """``fn(*args, **kwargs)`` with reproducible buffer addresses: Open3D's odometry and point routines.

    It runs on one long-lived thread of its own (so in its own malloc arena, which no relaxed code ever
    dirties) with the mmap threshold at ``MMAP_THRESHOLD_BYTES`` meanwhile: every buffer of at least 4 kB
    it allocates is mmapped, page-aligned, the smaller ones come from an arena holding nothing else — the
    allocation pattern the process-wide pin gave, without the page faults of every numpy array elsewhere.
    The caller waits; exceptions propagate.  Anything handed to Open3D must be allocated inside ``fn``
    (Open3D's tensor ``Image`` shares a numpy array's memory).  Called from inside ``fn`` it simply calls.
    Without the pin (``WOUNDVIEW_MALLOC_PINNED=0``, not glibc) it runs ``fn`` here.
    """
    global _executor, _worker_ident
    if not _done or threading.get_ident() == _worker_ident:
        return fn(*args, **kwargs)
    with _lock:
        if _executor is None:
            from concurrent.futures import ThreadPoolExecutor

            def _mark():
                global _worker_ident
                _worker_ident = threading.get_ident()

            _executor = ThreadPoolExecutor(1, thread_name_prefix="woundview-pinned", initializer=_mark)

    def job():
        with pinned_allocation():
            return fn(*args, **kwargs)

    return _executor.submit(job).result()


def _forget_worker() -> None:  # a forked child has no worker thread: it makes its own when it needs one
    global _executor, _worker_ident, _lock
    _executor, _worker_ident, _lock = None, None, threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_worker)


def blind_left_border(depth_m, levels: int, columns_per_level: int = 4):
    """A copy of ``depth_m`` with its leftmost columns invalid (0), wide enough for every pyramid level."""
    import numpy as np

    n = int(columns_per_level) * 2 ** max(0, int(levels) - 1)
    if n <= 0:
        return depth_m
    out = np.array(depth_m, dtype=np.float32, copy=True)
    out[:, :n] = 0.0
    return out
