"""Importing the web app's session folders (saved before the store existed) into the store.

Two forms of ``session.json`` (schema ``woundview/session/1``) are read; both
are documented in ``docs/records.md``:

* **as the app saves it** (``woundview/ui/controller.py``)::

      sessions/<patient_id>/<wound_id>/<stamp>/session.json
        {"patient_id", "wound_id", "saved_at" (local time), "versions": [{"version", "label", "folder"}],
         "shown_version", "source", "software"}
      .../<stamp>/v1/, v2/ …   each a `woundview measure` output folder
      .../<stamp>/capture/     the RGB-D capture folder (optional)

  One session becomes one visit; its versions become measurement versions of
  that visit in order, with the version shown when the app saved last (so it
  is the visit's current one).  The capture folder is stored with the first.

* **the nested form** (for other tools)::

      {"patient": {"pseudonym", "name"?, "external_ref"?, "birth_date"?},
       "wound": {"label", "body_site", "clock_reference"?, "head_direction"?},
       "visited_at" (ISO 8601 with zone), "measure_dir", "device"?, "image"?, "observations"?}

Optional in both: ``body_site``/``clock_reference`` (app form: top level),
``visited_at``, ``device``, ``image``, ``observations``, ``id``.  Importing is
idempotent: a session whose first version (same files, same SHA-256
manifest) is already stored for that wound is skipped, so the app may import
its whole ``sessions/`` folder at every start.  Folders ending in ``.tmp``
(a save the app did not finish) are never imported.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from ..errors import CaptureError, InputError, WoundviewError
from .files import sha256_file
from .measure_folder import manifest_sha256, read_measure_folder
from .store import Actor, Store, StoreError

log = logging.getLogger(__name__)

SESSION_SCHEMA = "woundview/session/1"
UNKNOWN_SITE = "not recorded"


@dataclass
class ImportResult:
    folder: Path
    status: str  # imported | skipped | failed
    message: str = ""
    wound_id: int | None = None
    visit_id: int | None = None
    measurement_ids: list[int] = field(default_factory=list)


@dataclass
class _Session:
    pseudonym: str
    patient: dict[str, Any]
    wound_label: str
    body_site: str
    clock_reference: str
    head_direction: Any
    visited_at: datetime | None
    versions: list[tuple[Path, str]]  # (measure folder, label) in import order
    capture_dir: Path | None
    device: dict | None
    image: Path | None
    observations: list[dict]
    session_id: Any
    operator: Any


def _inside(folder: Path, rel: str, what: str) -> Path:
    p = (folder / rel).resolve()
    if p != folder.resolve() and folder.resolve() not in p.parents:
        raise CaptureError(f"{folder / 'session.json'}: {what} {rel!r} leaves the session folder")
    return p


def _time(value: Any, where: Path) -> datetime | None:
    if not value:
        return None
    try:
        t = datetime.fromisoformat(str(value).replace("Z", "+00:00"))
    except ValueError as exc:
        raise CaptureError(f"{where}: time {value!r} is not ISO 8601") from exc
    if t.tzinfo is None:
        t = t.astimezone()  # the app writes the station's local time without a zone
    return t.astimezone(timezone.utc)


def read_session(folder: Path) -> _Session:
    sj = folder / "session.json"
    try:
        doc = json.loads(sj.read_text())
    except FileNotFoundError as exc:
        raise CaptureError(f"{folder}: no session.json") from exc
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CaptureError(f"{sj}: not readable JSON ({exc})") from exc
    if not isinstance(doc, dict) or doc.get("schema") != SESSION_SCHEMA:
        raise CaptureError(
            f"{sj}: schema is {doc.get('schema') if isinstance(doc, dict) else None!r}, expected {SESSION_SCHEMA!r}"
        )
    image = _inside(folder, doc["image"], "image") if doc.get("image") else None
    if image is not None and not image.is_file():
        raise CaptureError(f"{sj}: image {doc['image']!r} is not a file")
    common = dict(
        device=doc.get("device") if isinstance(doc.get("device"), dict) else None,
        image=image,
        observations=list(doc.get("observations") or []),
        session_id=doc.get("id"),
        operator=doc.get("operator"),
    )
    if "patient_id" in doc:  # as the app saves it
        if not doc.get("wound_id"):
            raise CaptureError(f"{sj}: wound_id is required")
        rows = doc.get("versions") or []
        if not rows:
            raise CaptureError(f"{sj}: no versions listed")
        shown = doc.get("shown_version")
        rows = sorted(rows, key=lambda r: (r.get("version") == shown, r.get("version", 0)))
        versions = [
            (_inside(folder, r["folder"], "version folder"), str(r.get("label") or f"version {r.get('version')}"))
            for r in rows
        ]
        cap = folder / "capture"
        return _Session(
            str(doc["patient_id"]),
            {},
            str(doc["wound_id"]),
            doc.get("body_site") or UNKNOWN_SITE,
            doc.get("clock_reference", "head"),
            doc.get("head_direction"),
            _time(doc.get("visited_at") or doc.get("saved_at"), sj),
            versions,
            cap if cap.is_dir() else None,
            **common,
        )
    patient, wound = doc.get("patient"), doc.get("wound")
    if not isinstance(patient, dict) or not patient.get("pseudonym"):
        raise CaptureError(f"{sj}: patient.pseudonym (or patient_id) is required")
    if not isinstance(wound, dict):
        raise CaptureError(f"{sj}: wound (or wound_id) is required")
    mdir = _inside(folder, doc["measure_dir"], "measure_dir") if doc.get("measure_dir") else folder
    return _Session(
        str(patient["pseudonym"]),
        patient,
        str(wound.get("label") or "W1"),
        wound.get("body_site") or UNKNOWN_SITE,
        wound.get("clock_reference", "head"),
        wound.get("head_direction"),
        _time(doc.get("visited_at"), sj),
        [(mdir, "measured")],
        None,
        **common,
    )


def _capture_files(capture_dir: Path | None) -> dict[str, Path]:
    if capture_dir is None:
        return {}
    return {
        f"capture/{p.relative_to(capture_dir).as_posix()}": p
        for p in sorted(capture_dir.rglob("*"))
        if p.is_file() and not p.name.endswith(".tmp")
    }


def import_session(store: Store, folder: str | Path, *, actor: Actor | None = None) -> ImportResult:
    folder = Path(folder)
    try:
        s = read_session(folder)
        folders = [read_measure_folder(p) for p, _ in s.versions]  # all readable before anything is stored
        pid = store.find_patient(s.pseudonym)
        if pid is None:
            pid = store.create_patient(
                pseudonym=s.pseudonym,
                name=s.patient.get("name"),
                external_ref=s.patient.get("external_ref"),
                birth_date=s.patient.get("birth_date"),
                actor=actor,
            )
        wid = next((w["id"] for w in store.wounds_of(pid) if w["label"] == s.wound_label), None)
        if wid is None:
            head = s.head_direction if isinstance(s.head_direction, (list, tuple)) else None
            wid = store.add_wound(
                pid,
                s.body_site,
                label=s.wound_label,
                clock_reference=s.clock_reference,
                head_direction=head,
                actor=actor,
            )
        first_extra = _capture_files(s.capture_dir)
        if s.image is not None:
            first_extra["image"] = s.image
        manifest = manifest_sha256({r: sha256_file(f) for r, f in dict(folders[0].files, **first_extra).items()})
        if store.has_capture(wid, manifest):
            return ImportResult(folder, "skipped", "already imported", wid)
        source = {"kind": "session", "session_id": s.session_id, "operator": s.operator}
        visit_id, ids = None, []
        for i, (path, label) in enumerate(s.versions):
            saved = store.save_measurement(
                wid,
                path,
                visit_id=visit_id,
                visited_at=s.visited_at,
                device=s.device,
                source=source,
                extra_files=first_extra if i == 0 else None,
                actor=actor,
                reason=f"imported from a session folder: {label}",
            )
            visit_id = saved.visit_id
            ids.append(saved.measurement_id)
        for obs in s.observations:
            store.add_observation(visit_id, actor=actor, **obs)
        return ImportResult(folder, "imported", "", wid, visit_id, ids)
    except (WoundviewError, InputError, StoreError, OSError, TypeError, KeyError) as exc:
        log.warning("session %s not imported: %s", folder, exc)
        return ImportResult(folder, "failed", str(exc))


def import_sessions(store: Store, root: str | Path, *, actor: Actor | None = None) -> list[ImportResult]:
    """Import every folder under ``root`` (itself included) holding a ``session.json``, oldest path first."""
    root = Path(root)
    folders = sorted(
        {
            p.parent
            for p in root.rglob("session.json")
            if not any(part.endswith(".tmp") for part in p.relative_to(root).parts)
        }
    )
    return [import_session(store, f, actor=actor) for f in folders]
