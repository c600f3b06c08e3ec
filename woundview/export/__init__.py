"""Exports of measurements: FHIR R4, CSV, versioned JSON, PLY, GLB, a printable HTML report and a one-page PDF.

``export_source(SOURCE, store=...)`` reads a measure output folder or a store
reference (``wound:ID``, ``visit:ID``); ``write_export(source, fmt, out,
deidentify=...)`` writes one format; ``export_from_store(store, ...)`` does both
and writes the audit entry.  See ``docs/records.md``.
"""

from __future__ import annotations

from pathlib import Path

from .source import ExportError, ExportRecord, ExportSource, deidentify, from_measure_folder, from_store

FORMATS = ("fhir", "csv", "json", "ply", "glb", "report", "pdf")

__all__ = [
    "FORMATS",
    "ExportError",
    "ExportRecord",
    "ExportSource",
    "deidentify",
    "export_source",
    "export_from_store",
    "write_export",
    "from_measure_folder",
    "from_store",
]


def export_source(source: str | Path, *, store=None, versions: str = "current") -> ExportSource:
    s = str(source)
    if s.startswith(("wound:", "visit:")):
        if store is None:
            raise ExportError(f"{s}: a store reference needs the store (--data DIR or --database URL)")
        return from_store(store, s, versions=versions)
    return from_measure_folder(Path(s))


def write_export(source: ExportSource, fmt: str, out: str | Path, *, deidentify: bool = False) -> Path:
    out = Path(out)
    if fmt == "fhir":
        from .fhir import write_fhir as w
    elif fmt == "csv":
        from .tables import write_csv as w
    elif fmt == "json":
        from .tables import write_json as w
    elif fmt == "ply":
        from .meshes import write_ply as w
    elif fmt == "glb":
        from .meshes import write_glb as w
    elif fmt == "report":
        from .report import write_report as w
    elif fmt == "pdf":
        from .pdf import write_pdf as w
    else:
        raise ExportError(f"format {fmt!r}: expected one of {', '.join(FORMATS)}")
    w(source, out, deidentify_=deidentify)
    return out


def export_from_store(
    store,
    source: str,
    fmt: str,
    out: str | Path,
    *,
    deidentify: bool = False,
    actor=None,
    versions: str = "current",
) -> Path:
    """Write ``source`` (``wound:ID``, ``visit:ID`` or a measure folder) as ``fmt`` to ``out``, audited in ``store``.

    ``versions="all"`` (CSV and JSON): every version of each visit, not only its current one.  ``actor``: the
    :class:`woundview.records.Actor` the audit names (default: the store's).
    """
    if versions == "all" and fmt not in ("csv", "json"):
        raise ExportError(f"--versions all: a {fmt} export shows one version per visit; use csv or json")
    src = export_source(source, store=store, versions=versions)
    path = write_export(src, fmt, out, deidentify=deidentify)
    store.log_action(
        "export",
        actor=actor,
        patient_id=src.patient_id,
        wound_id=src.wound_id,
        source=source if ":" in source else "measure folder",
        format=fmt,
        deidentified=deidentify,
        **({"versions": versions} if versions != "current" else {}),
    )
    return path
