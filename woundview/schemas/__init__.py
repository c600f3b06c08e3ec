"""The published JSON Schemas (draft 2020-12) of the files woundview writes, shipped in the package.

``measurements.schema.json`` (``measurements.json``, :class:`woundview.types.Measurements`),
``reconstruction.schema.json`` (``reconstruction.json``, :class:`woundview.results.ReconstructionRecord`) and
``segmentation.schema.json`` (``woundview segment --json``, :class:`woundview.results.SegmentationSummary`).
The models are what the code reads and writes; these files say the same for other programs (the tests hold
the two to each other and validate every file the commands write against them).
"""

from __future__ import annotations

import json
from importlib import resources

__all__ = ["NAMES", "load", "text"]

#: the documents with a published schema: name → file in this package
NAMES = {
    "measurements": "measurements.schema.json",
    "reconstruction": "reconstruction.schema.json",
    "segmentation": "segmentation.schema.json",
}


def text(name: str) -> str:
    """The schema file of ``name`` (a key of :data:`NAMES`) as shipped."""
    if name not in NAMES:
        raise KeyError(f"no published schema {name!r} (expected one of {', '.join(NAMES)})")
    return resources.files(__name__).joinpath(NAMES[name]).read_text(encoding="utf-8")


def load(name: str) -> dict:
    """The JSON Schema of ``name`` (``"measurements"``, ``"reconstruction"`` or ``"segmentation"``) as a dict."""
    return json.loads(text(name))
