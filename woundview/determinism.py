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
(``registration._Odometry.solve``) and the mesher's banded solve on one BLAS
thread (``meshing._one_blas_thread``).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import sys

log = logging.getLogger(__name__)

__all__ = ["pin_allocation", "relaxed_allocation", "MMAP_THRESHOLD_BYTES", "blind_left_border"]

#: buffers at least this large are mmapped (page-aligned).  At 64 kB the quarter-resolution tracking's pyramid
#: levels (80x60 float: 19 kB) still came from the heap: tests/test_reconstruct.py failed its in-process
#: determinism test in 2 of 8 runs (poses 3e-6 apart); at 4 kB it passed 8 of 8
MMAP_THRESHOLD_BYTES = 4 * 1024
_M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter number
_done = False


def pin_allocation() -> bool:
    """Fix glibc's mmap threshold once per process (True when it is set; a no-op off glibc).

    ``WOUNDVIEW_MALLOC_PINNED=0`` leaves malloc alone (results may then differ in the last bits);
    ``WOUNDVIEW_MMAP_THRESHOLD=BYTES`` sets another threshold (how the 4 kB choice was measured).
    """
    global _done
    if _done:
        return True
    if os.environ.get("WOUNDVIEW_MALLOC_PINNED", "1") == "0" or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        ok = bool(libc.mallopt(_M_MMAP_THRESHOLD, int(os.environ.get("WOUNDVIEW_MMAP_THRESHOLD",
                                                                     MMAP_THRESHOLD_BYTES))))
    except (OSError, AttributeError):  # not glibc
        log.debug("mallopt unavailable: allocation alignment not pinned")
        return False
    _done = ok
    return ok


@contextlib.contextmanager
def relaxed_allocation(threshold_bytes: int = 32 * 2**20):
    """Inside, buffers below ``threshold_bytes`` come from the heap again (the pin is restored after).

    For work whose results do not depend on buffer alignment but which allocates and frees many
    mid-sized buffers: with every buffer over a few kB mmapped, each one is fresh zeroed pages.  Measured on
    a 300-iteration DiGS fit (torch, one thread): 56 s CPU (30 s of it system time, 10.9 M page faults)
    pinned against 19 s relaxed, the same mesh to the last bit.
    """
    if not _done:
        yield
        return
    libc = ctypes.CDLL("libc.so.6")
    libc.mallopt(_M_MMAP_THRESHOLD, int(threshold_bytes))
    try:
        yield
    finally:
        libc.mallopt(_M_MMAP_THRESHOLD, int(os.environ.get("WOUNDVIEW_MMAP_THRESHOLD", MMAP_THRESHOLD_BYTES)))


def blind_left_border(depth_m, levels: int, columns_per_level: int = 4):
    """A copy of ``depth_m`` with its leftmost columns invalid (0), wide enough for every pyramid level."""
    import numpy as np

    n = int(columns_per_level) * 2 ** max(0, int(levels) - 1)
    if n <= 0:
        return depth_m
    out = np.array(depth_m, dtype=np.float32, copy=True)
    out[:, :n] = 0.0
    return out
