"""Import Open3D on a machine without the system libusb.

``import open3d`` fails with ``ImportError: libusb-1.0.so.0`` on a fresh
Debian machine.  The PyPI package ``libusb-package`` carries the library; we
load it globally before the first ``import open3d`` so that a pip-only install
works (verified in ``shared/docs/libraries.md``).  Everything in woundview
imports Open3D through :func:`open3d`.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import logging

log = logging.getLogger(__name__)


def preload_libusb() -> None:
    if ctypes.util.find_library("usb-1.0"):
        return
    try:
        import libusb_package

        path = libusb_package.get_library_path()
    except Exception:  # noqa: BLE001 — optional helper; open3d's own error is clearer
        log.debug("libusb_package not available")
        return
    if path:
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)


@functools.cache
def open3d():
    preload_libusb()
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    return o3d
