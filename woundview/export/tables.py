"""CSV (one row per measurement) and versioned JSON with provenance."""

from __future__ import annotations

import csv
import io
import json
from datetime import datetime
from pathlib import Path
from typing import Any

from .. import __version__
from ..io import atomic_write_bytes
from ..types import MEASUREMENT_KEYS
from .source import ExportRecord, ExportSource, deidentify

JSON_SCHEMA = "woundview/export/1"
_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def neutralise(cell: Any) -> Any:
    """Text that a spreadsheet would run as a formula gets a leading apostrophe; numbers stay numbers."""
    if isinstance(cell, str) and cell.startswith(_FORMULA_START):
        return "'" + cell
    return cell


def csv_columns(deidentified: bool) -> list[str]:
    cols = [
        "measurement_id",
        "version",
        "patient",
        *([] if deidentified else ["patient_name", "external_ref"]),
        "wound_label",
        "body_site",
        "visit_id",
        "visited_at" if not deidentified else "visit_year",
        "quality_status",
        "quality_reasons",
    ]
    cols += list(MEASUREMENT_KEYS)
    cols += [f"sigma_{k}" for k in MEASUREMENT_KEYS]
    cols += [
        "area_sdc_mm2",
        "algorithm_version",
        "model_version",
        "capture_sha256",
        "device",
        *([] if deidentified else ["device_serial"]),
    ]
    cols += [f"{k}_status" for k in MEASUREMENT_KEYS]  # each number's own status (appended: older columns keep place)
    # which version this is (issue 15: an old pipeline's numbers beside a re-analysis's; appended, as above)
    cols += ["current", *([] if deidentified else ["label"]), "reanalysis_of_version", "pipeline_fingerprint"]
    return cols


def csv_row(rec: ExportRecord) -> dict[str, Any]:
    d = rec.deidentified
    row: dict[str, Any] = {
        "measurement_id": rec.provenance.get("measurement_id"),
        "version": rec.provenance.get("version"),
        "patient": rec.patient.get("pseudonym"),
        "wound_label": rec.wound.get("label"),
        "body_site": rec.wound.get("body_site"),
        "visit_id": rec.visit.get("id"),
        "quality_status": rec.quality_status,
        "quality_reasons": "; ".join(rec.quality_reasons),
        "area_sdc_mm2": rec.value("area_sdc_mm2"),
        "algorithm_version": rec.provenance.get("algorithm_version"),
        "model_version": rec.provenance.get("model_version"),
        "capture_sha256": rec.provenance.get("capture_sha256"),
        "device": rec.device.get("name") or rec.device.get("model"),
    }
    if d:
        row["visit_year"] = rec.visit.get("year")
    else:
        t = rec.visit.get("visited_at")
        row.update(
            patient_name=rec.patient.get("name"),
            external_ref=rec.patient.get("external_ref"),
            visited_at=t.isoformat(timespec="seconds") if isinstance(t, datetime) else t,
            device_serial=rec.device.get("serial"),
        )
    ra = rec.provenance.get("reanalysis") or {}
    # text, not a bool: the CSV quotes every non-number (QUOTE_NONNUMERIC) and a bool would be written as one
    row.update(
        current="true" if rec.provenance.get("current", True) else "false",
        reanalysis_of_version=ra.get("of_version"),
        pipeline_fingerprint=ra.get("fingerprint"),
    )
    if not d:
        row["label"] = rec.provenance.get("label")
    q = rec.quality
    for k in MEASUREMENT_KEYS:
        row[k] = rec.value(k)
        row[f"sigma_{k}"] = rec.sigma(k)
        row[f"{k}_status"] = q.status_of(k)
    return row


def csv_text(source: ExportSource, *, deidentify_: bool = False) -> str:
    records = [deidentify(r) if deidentify_ else r for r in source.records]
    cols = csv_columns(deidentify_)
    buf = io.StringIO()
    # QUOTE_NONNUMERIC: every text cell is quoted, numbers are written bare so a spreadsheet reads numbers
    w = csv.DictWriter(buf, fieldnames=cols, quoting=csv.QUOTE_NONNUMERIC, lineterminator="\r\n")
    w.writeheader()
    for rec in records:
        row = csv_row(rec)
        w.writerow({c: ("" if row.get(c) is None else neutralise(row[c])) for c in cols})
    return buf.getvalue()


def write_csv(source: ExportSource, out: Path, *, deidentify_: bool = False) -> None:
    atomic_write_bytes(out, csv_text(source, deidentify_=deidentify_).encode("utf-8"))


def json_document(source: ExportSource, *, deidentify_: bool = False) -> dict[str, Any]:
    records = [deidentify(r) if deidentify_ else r for r in source.records]
    out_records = []
    for rec in records:
        visit = dict(rec.visit)
        if isinstance(visit.get("visited_at"), datetime):
            visit["visited_at"] = visit["visited_at"].isoformat()
        out_records.append(
            {
                "patient": {k: v for k, v in rec.patient.items() if v is not None},
                "wound": {k: v for k, v in rec.wound.items() if v is not None},
                "visit": visit,
                "device": rec.device,
                "measurements": rec.measurements,
                "observations": rec.observations,
                "provenance": rec.provenance,
            }
        )
    doc: dict[str, Any] = {
        "schema": JSON_SCHEMA,
        "generator": {"name": "woundview", "version": __version__},
        "deidentified": deidentify_,
        "units": {"length": "mm", "area": "mm2", "volume": "mm3"},
        "records": out_records,
    }
    if source.history is not None:
        h = source.history.to_dict()
        if deidentify_:
            for p in h["points"]:
                p["visited_at"] = p["visited_at"][:4] if p.get("visited_at") else None
        doc["history"] = h
    return doc


def write_json(source: ExportSource, out: Path, *, deidentify_: bool = False) -> None:
    text = json.dumps(json_document(source, deidentify_=deidentify_), indent=2, default=str) + "\n"
    atomic_write_bytes(out, text.encode())


def read_json_export(path: Path) -> dict[str, Any]:
    """Read a JSON export back (checks the schema)."""
    from .source import ExportError

    doc = json.loads(Path(path).read_text())
    if doc.get("schema") != JSON_SCHEMA:
        raise ExportError(f"{path}: schema {doc.get('schema')!r}, expected {JSON_SCHEMA!r}")
    return doc
