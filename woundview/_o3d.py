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
    except Exception:
        log.debug("libusb_package not available")
        return
    if path:
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)


_PLOTLY = "open3d.visualization.draw_plotly"


def _defer_plotly() -> None:
    """Let ``import open3d`` skip its plotly viewer, which imports Dash and Plotly: 0.35–0.45 s of CPU time
    of every ``measure`` (of about 0.9 s for the whole import), for functions woundview never calls.

    A stand-in module takes its place in ``sys.modules``; calling one of its functions imports the real one.
    """
    import importlib
    import sys
    import types

    if _PLOTLY in sys.modules or "open3d" in sys.modules:
        return
    stub = types.ModuleType(_PLOTLY, "woundview: stands in for Open3D's plotly viewer until it is used")

    def deferred(name):
        def call(*args, **kwargs):
            if sys.modules.get(_PLOTLY) is stub:
                del sys.modules[_PLOTLY]
            real = importlib.import_module(_PLOTLY)
            return getattr(real, name)(*args, **kwargs)

        call.__name__ = name
        return call

    for name in ("get_plotly_fig", "draw_plotly", "draw_plotly_server"):
        setattr(stub, name, deferred(name))
    sys.modules[_PLOTLY] = stub


@functools.cache
def open3d():
    preload_libusb()
    _defer_plotly()
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    return o3d
