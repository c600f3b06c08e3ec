"""Where the package's shipped files are found at run time.

``static/`` sits at the top of the repository and is copied into the wheel as
``woundview/static``; an editable install finds it beside the package.
"""

from __future__ import annotations

from pathlib import Path

_PKG = Path(__file__).resolve().parent


def static_dir() -> Path:
    for cand in (_PKG / "static", _PKG.parent / "static"):
        if cand.is_dir():
            return cand
    raise FileNotFoundError("woundview's static/ folder is missing from this installation")


def models_dir() -> Path:
    return _PKG / "models"
