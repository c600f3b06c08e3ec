"""Import SciPy without formatting the array-API notes of its docstrings.

SciPy ≥ 1.15 decorates its array-API functions with ``xp_capabilities``, which parses each function's
docstring (numpydoc's ``FunctionDoc``) at import to append a support table: 396 docstrings for the
modules ``measure`` uses, about 0.25 s of CPU of every ``woundview measure`` (measured beside the
plain import, loaded, docs/reconstruction.md "Speed").  woundview never reads those docstrings, so while
:func:`install` is in force the decorator leaves each docstring as it is: the functions themselves, and
SciPy's capability table, are unchanged.  The ``woundview`` command installs it at start-up (``woundview.cli``);
importing the library alone leaves SciPy as it is.  ``WOUNDVIEW_SCIPY_DOCS=1`` turns it off (SciPy's own docstrings,
as in ``help()``).
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import logging
import os
import sys

log = logging.getLogger(__name__)

_TARGET = "scipy._lib._array_api"


class _PlainDoc(dict):
    """Stands in for SciPy's ``FunctionDoc`` inside ``xp_capabilities``: ``doc["Notes"].append(note)`` is
    ignored and ``str(doc)`` gives a signature line and the function's own docstring back."""

    def __init__(self, func) -> None:
        super().__init__(Notes=[])
        self._doc = getattr(func, "__doc__", None) or ""

    def __str__(self) -> str:
        return "\n" + self._doc


def _patch(module) -> None:
    if hasattr(module, "FunctionDoc") and hasattr(module, "xp_capabilities"):
        module.FunctionDoc = _PlainDoc
    else:  # another SciPy: nothing to do
        log.debug("%s has no FunctionDoc/xp_capabilities: docstrings left to SciPy", _TARGET)


class _Finder(importlib.abc.MetaPathFinder):
    """Patches ``scipy._lib._array_api`` right after it runs, before any SciPy function is decorated."""

    def find_spec(self, name, path, target=None):
        if name != _TARGET:
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(name, path, target)
            if spec is not None and spec.loader is not None and hasattr(spec.loader, "exec_module"):
                loader = spec.loader  # bound once: the class below is made and returned in this iteration

                class _Loader(importlib.abc.Loader):
                    def create_module(self, s):
                        return loader.create_module(s)  # noqa: B023 — returned in the same iteration

                    def exec_module(self, module):
                        loader.exec_module(module)  # noqa: B023 — returned in the same iteration
                        _patch(module)

                spec.loader = _Loader()
                return spec
            if spec is not None:
                return spec
        return None


_installed = False


def install() -> bool:
    """Leave SciPy's array-API docstrings unformatted from now on (True when in force)."""
    global _installed
    if _installed:
        return True
    if os.environ.get("WOUNDVIEW_SCIPY_DOCS", "0") == "1":
        return False
    if _TARGET in sys.modules:  # already imported: its decorators have run, only the later ones are spared
        _patch(sys.modules[_TARGET])
    else:
        sys.meta_path.insert(0, _Finder())
    _installed = True
    return True
