"""What an export reads: one or more measurement records, from a measure folder or from the store."""

from __future__ import annotations

import copy
import hashlib
import json
import re
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from ..errors import InputError, WoundviewError
from ..records.files import sha256_file
from ..records.measure_folder import read_measure_folder
from ..types import MEASUREMENT_KEYS, Quality


class ExportError(WoundviewError):
    """The source cannot be exported in the format asked (for instance a rejected measurement as FHIR)."""


@dataclass
class ExportRecord:
    """One measurement version with everything an export may show about it."""

    measurements: dict[str, Any]  # the measurements.json document
    patient: dict[str, Any] = field(default_factory=dict)  # pseudonym, name, external_ref, birth_date
    wound: dict[str, Any] = field(default_factory=dict)  # id, label, body_site, body_site_code, clock_reference
    visit: dict[str, Any] = field(default_factory=dict)  # id, visited_at (aware UTC datetime)
    provenance: dict[str, Any] = field(default_factory=dict)
    device: dict[str, Any] = field(default_factory=dict)  # name, serial, ...
    files: dict[str, Path] = field(default_factory=dict)  # role → path (mesh, wound_bed, image)
    file_hashes: dict[str, str] = field(default_factory=dict)  # role → recorded SHA-256 (store records)
    observations: list[dict[str, Any]] = field(default_factory=list)
    deidentified: bool = False

    @property
    def quality_status(self) -> str:
        return self.measurements["quality"]["status"]

    @property
    def quality_reasons(self) -> list[str]:
        return list(self.measurements["quality"].get("reasons", []))

    @property
    def quality(self) -> Quality:
        """The quality with each number's own status (a document without ``by_measure``: all the overall one)."""
        try:
            return Quality.from_dict(self.measurements["quality"])
        except InputError as exc:
            raise ExportError(f"this measurement's quality is damaged ({exc}); not exported") from None

    def value(self, key: str) -> float | None:
        v = self.measurements.get(key)
        return None if v is None else float(v)

    def sigma(self, key: str) -> float | None:
        v = (self.measurements.get("uncertainty") or {}).get(key)
        return None if v is None else float(v)

    def checked_file(self, role: str) -> Path:
        """The file of ``role``, after checking it against its recorded SHA-256."""
        p = self.files.get(role)
        if p is None or not Path(p).is_file():
            raise ExportError(f"this measurement has no {role} file" + (f" ({p} is missing)" if p else ""))
        want = self.file_hashes.get(role)
        if want is not None and sha256_file(p) != want:
            raise ExportError(f"{p}: the file is damaged (its SHA-256 differs from the record); not exported")
        return Path(p)


@dataclass
class ExportSource:
    records: list[ExportRecord]
    history: Any = None  # woundview.records.WoundHistory for store sources
    kind: str = "folder"  # folder | wound | visit
    patient_id: int | None = None
    wound_id: int | None = None


def _iso_utc(t: datetime | None) -> datetime | None:
    if t is None:
        return None
    return t.replace(tzinfo=timezone.utc) if t.tzinfo is None else t.astimezone(timezone.utc)


def from_measure_folder(path: str | Path) -> ExportSource:
    """A measure output folder; a ``session.json`` in it or in its parent supplies patient, wound and time."""
    mf = read_measure_folder(path)
    rec = ExportRecord(copy.deepcopy(mf.measurements), files=dict(mf.files))
    session = None
    for cand in (mf.path / "session.json", mf.path.parent / "session.json"):
        if cand.is_file():
            try:
                session = json.loads(cand.read_text())
            except (OSError, json.JSONDecodeError):
                session = None
            if isinstance(session, dict):
                img = session.get("image")
                if img and (cand.parent / img).is_file():
                    rec.files.setdefault("image", cand.parent / img)
                break
    if isinstance(session, dict):
        rec.patient = dict(session.get("patient") or {})
        rec.wound = dict(session.get("wound") or {})
        if session.get("visited_at"):
            from ..records.store import to_utc_naive

            rec.visit = {"visited_at": _iso_utc(to_utc_naive(session["visited_at"]))}
        rec.device = dict(session.get("device") or {})
    if "visited_at" not in rec.visit:
        mtime = (mf.path / "measurements.json").stat().st_mtime
        rec.visit["visited_at"] = datetime.fromtimestamp(mtime, timezone.utc)
    if not rec.device and isinstance(mf.measurements.get("device"), dict):
        rec.device = dict(mf.measurements["device"])
    versions = mf.measurements.get("versions") or {}
    hashes = {role: sha256_file(p) for role, p in mf.files.items()}
    from ..records.measure_folder import manifest_sha256

    rec.provenance = {
        "source": "measure folder",
        "algorithm_version": versions.get("woundview") or versions.get("algorithm"),
        "model_version": versions.get("segmentation_model") or versions.get("model"),
        "parameters": mf.measurements.get("parameters") or {},
        "capture_sha256": manifest_sha256(hashes),
        "files": hashes,
        "version": 1,
    }
    return ExportSource([rec], kind="folder")


def from_store(store, ref: str, *, versions: str = "current") -> ExportSource:
    """``wound:ID`` (every visit, its current version each) or ``visit:ID`` (that visit) from the store.

    ``versions="all"``: every version of each visit (oldest first; ``provenance.current`` says which one is the
    visit's current): an old pipeline's numbers beside a re-analysis's.  The history is the current versions'."""
    if versions not in ("current", "all"):
        raise ExportError(f"versions {versions!r}: expected current or all")
    kind, _, ident = ref.partition(":")
    try:
        n = int(ident)
    except ValueError:
        raise ExportError(f"source {ref!r}: expected wound:ID or visit:ID with a number") from None
    if kind == "visit":
        visit = store.visit(n)
        wound = store.wound(visit["wound_id"])
        visits = [visit]
    elif kind == "wound":
        wound = store.wound(n)
        visits = store.visits_of(n)
    else:
        raise ExportError(f"source {ref!r}: expected wound:ID, visit:ID or a measure output folder")
    patient = store.patient(wound["patient_id"])
    records = []
    for v in visits:
        row = store.current_measurement(v["id"])
        if row is None:
            continue
        if versions == "all":
            for other in store.measurement_versions(v["id"]):
                records.append(_record_from_row(store, patient, wound, v, other, current=other["id"] == row["id"]))
        else:
            records.append(_record_from_row(store, patient, wound, v, row))
    if not records:
        raise ExportError(f"{ref}: no measurement stored")
    history = store.wound_history(wound["id"])
    if kind == "visit":
        t = records[0].visit["visited_at"]
        history.points = [p for p in history.points if p.visited_at is None or p.visited_at <= t]
    return ExportSource(records, history, kind, patient["id"], wound["id"])


def _record_from_row(store, patient, wound, visit, row, *, current: bool = True) -> ExportRecord:
    from ..records.store import version_label

    files, hashes, device = {}, {}, {}
    if row["capture_id"] is not None:
        for role, (p, digest) in store.measurement_files(row["id"]).items():
            files[role], hashes[role] = p, digest
        device = store.capture(row["capture_id"])["device"] or {}
    return ExportRecord(
        copy.deepcopy(row["document"]),
        patient={k: patient[k] for k in ("pseudonym", "name", "external_ref", "birth_date")},
        wound={k: wound[k] for k in ("id", "label", "body_site", "body_site_code", "clock_reference")},
        visit={"id": visit["id"], "visited_at": _iso_utc(visit["visited_at"])},
        provenance={
            "source": "store",
            "measurement_id": row["id"],
            "version": row["version"],
            "label": version_label(row["reason"]),
            "current": current,
            "reanalysis": _reanalysis_of(row["parameters"]),
            "versions": len(store.measurement_versions(visit["id"])),
            "supersedes_id": row["supersedes_id"],
            "created_at": _iso_utc(row["created_at"]).isoformat(),
            "created_by": row["created_by"],
            "reason": row["reason"],
            "algorithm_version": row["algorithm_version"],
            "model_version": row["model_version"],
            "parameters": row["parameters"],
            "capture_sha256": row["capture_sha256"],
            "files": hashes,
        },
        device=dict(device),
        files=files,
        file_hashes=hashes,
        observations=[
            {k: o[k] for k in ("undermining", "tunnelling", "tissue", "exudate_amount", "exudate_type", "note")}
            for o in store.observations(visit["id"])
        ],
    )


def _deidentified_parameters(params):
    """A version's parameters without what names a place or a machine: the worker's host, a model file's folder,
    the pipeline's source path details; the options and the fingerprint stay."""
    if not isinstance(params, dict):
        return params
    out = copy.deepcopy(params)
    opts = out.get("options")
    if isinstance(opts, dict) and opts.get("model"):
        opts["model"] = Path(str(opts["model"])).name
    ra = out.get("reanalysis")
    if isinstance(ra, dict):
        for k in ("worker", "seconds", "phases"):
            ra.pop(k, None)
        pipe = ra.get("pipeline")
        if isinstance(pipe, dict) and isinstance(pipe.get("options"), dict) and pipe["options"].get("model"):
            pipe["options"]["model"] = Path(str(pipe["options"]["model"])).name
    return out


def _reanalysis_of(params) -> dict | None:
    """Which version a re-analysed version re-ran and under which pipeline (None for any other version)."""
    r = params.get("reanalysis") if isinstance(params, dict) else None
    if not isinstance(r, dict):
        return None
    return {
        "of_version": r.get("of_version"),
        "fingerprint": r.get("fingerprint"),
        "label": r.get("label"),
        "masks": r.get("masks"),
    }


# -- de-identification ------------------------------------------------------------------------------
#: the keys of measurements.json a de-identified export keeps (everything else is dropped)
DEID_MEASUREMENT_KEYS = (
    "schema",
    *MEASUREMENT_KEYS,
    "uncertainty",
    "area_sdc_mm2",
    "other_beds",
    "head_direction",
    "reference_frame",
    "keyframes",
    "quality",
    "versions",
    "units",
    "uncertainty_terms",
)
_DATE = re.compile(r"\b(\d{4})-\d{2}-\d{2}(?:[T ][0-9:.]+(?:Z|[+-]\d{2}:?\d{2})?)?")


def _year_only(v: Any) -> Any:
    if isinstance(v, str):
        return _DATE.sub(lambda mt: mt.group(1), v)
    if isinstance(v, dict):
        return {k: _year_only(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_year_only(x) for x in v]
    return v


def pseudonym_code(pseudonym: str | None) -> str:
    """A one-way code for a de-identified export (not the store's pseudonym)."""
    if not pseudonym:
        return "anon"
    return "anon-" + hashlib.sha256(("woundview-deid:" + pseudonym).encode()).hexdigest()[:12]


def deidentify(rec: ExportRecord) -> ExportRecord:
    """Drop names, record numbers, dates but the year, device serials, free text and staff names."""
    doc = {k: copy.deepcopy(rec.measurements[k]) for k in DEID_MEASUREMENT_KEYS if k in rec.measurements}
    doc = _year_only(doc)
    birth = rec.patient.get("birth_date")
    patient = {
        "pseudonym": pseudonym_code(rec.patient.get("pseudonym")),
        "birth_date": str(birth)[:4] if birth else None,
    }
    wound = {k: rec.wound.get(k) for k in ("label", "body_site", "body_site_code", "clock_reference")}
    t = rec.visit.get("visited_at")
    visit = {"year": t.year if t else None}
    device = {k: v for k, v in rec.device.items() if k in ("name", "model", "product_line", "firmware")}
    prov = {
        k: rec.provenance.get(k)
        for k in ("source", "version", "algorithm_version", "model_version", "parameters", "capture_sha256", "current")
    }
    ra = rec.provenance.get("reanalysis")
    prov["reanalysis"] = None if ra is None else {k: ra.get(k) for k in ("of_version", "fingerprint", "masks")}
    prov["parameters"] = _deidentified_parameters(prov.get("parameters"))
    prov = _year_only(prov)
    created = rec.provenance.get("created_at")
    if created:
        prov["created_year"] = int(str(created)[:4])
    obs = [
        {k: o.get(k) for k in ("undermining", "tunnelling", "tissue", "exudate_amount", "exudate_type")}
        for o in rec.observations
    ]
    # the masks and keyframe images too: the report's close-up is cropped around the outline (images are
    # re-encoded before they are embedded, so no metadata of theirs reaches an export)
    files = {
        k: v
        for k, v in rec.files.items()
        if k in ("mesh", "wound_bed", "image")
        or k.startswith(("capture/color/", "masks/", "keyframes/"))
        and not k.endswith(".json")
    }
    return replace(
        rec,
        measurements=doc,
        patient=patient,
        wound=wound,
        visit=visit,
        provenance=prov,
        device=device,
        files=files,
        observations=obs,
        deidentified=True,
    )
