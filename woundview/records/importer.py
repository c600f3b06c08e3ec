"""Importing the web app's session folders (saved before the store existed) into the store.

A session folder is a folder holding ``session.json`` and a ``woundview
measure`` output folder (``measure_dir`` inside it, or the session folder
itself when ``measurements.json`` sits beside ``session.json``).  The format is
documented in ``docs/records.md``.  Importing is idempotent: a session whose
capture (same files, same SHA-256 manifest) is already stored for that wound is
skipped, so the app may import its whole ``sessions/`` folder at every start.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import CaptureError, InputError, WoundviewError
from .measure_folder import read_measure_folder
from .store import Actor, Store, StoreError

log = logging.getLogger(__name__)

SESSION_SCHEMA = "woundview/session/1"


@dataclass
class ImportResult:
    folder: Path
    status: str                 # imported | skipped | failed
    message: str = ""
    wound_id: int | None = None
    visit_id: int | None = None
    measurement_id: int | None = None


def read_session(folder: Path) -> dict[str, Any]:
    sj = folder / "session.json"
    try:
        doc = json.loads(sj.read_text())
    except FileNotFoundError as exc:
        raise CaptureError(f"{folder}: no session.json") from exc
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CaptureError(f"{sj}: not readable JSON ({exc})") from exc
    if not isinstance(doc, dict) or doc.get("schema") != SESSION_SCHEMA:
        raise CaptureError(f"{sj}: schema is {doc.get('schema') if isinstance(doc, dict) else None!r}, "
                           f"expected {SESSION_SCHEMA!r}")
    patient = doc.get("patient")
    if not isinstance(patient, dict) or not patient.get("pseudonym"):
        raise CaptureError(f"{sj}: patient.pseudonym is required")
    wound = doc.get("wound")
    if not isinstance(wound, dict) or not wound.get("body_site"):
        raise CaptureError(f"{sj}: wound.body_site is required")
    if not doc.get("visited_at"):
        raise CaptureError(f"{sj}: visited_at (ISO 8601, UTC) is required")
    return doc


def session_measure_dir(folder: Path, doc: dict[str, Any]) -> Path:
    if doc.get("measure_dir"):
        p = (folder / doc["measure_dir"]).resolve()
        if folder.resolve() not in p.parents and p != folder.resolve():
            raise CaptureError(f"{folder / 'session.json'}: measure_dir {doc['measure_dir']!r} leaves the session folder")
        return p
    return folder


def import_session(store: Store, folder: str | Path, *, actor: Actor | None = None) -> ImportResult:
    folder = Path(folder)
    try:
        doc = read_session(folder)
        mdir = session_measure_dir(folder, doc)
        mf = read_measure_folder(mdir)
        p, w = doc["patient"], doc["wound"]
        pid = store.find_patient(p["pseudonym"])
        if pid is None:
            pid = store.create_patient(pseudonym=p["pseudonym"], name=p.get("name"),
                                       external_ref=p.get("external_ref"), birth_date=p.get("birth_date"),
                                       actor=actor)
        label = w.get("label") or "W1"
        wid = next((x["id"] for x in store.wounds_of(pid) if x["label"] == label), None)
        if wid is None:
            wid = store.add_wound(pid, w["body_site"], label=label, clock_reference=w.get("clock_reference", "head"),
                                  body_site_code=w.get("body_site_code"), head_direction=w.get("head_direction"),
                                  actor=actor)
        extra = {}
        if doc.get("image"):
            img = (folder / doc["image"]).resolve()
            if folder.resolve() not in img.parents or not img.is_file():
                raise CaptureError(f"{folder / 'session.json'}: image {doc['image']!r} is not a file in the session folder")
            extra["image"] = img
        files = dict(mf.files, **extra)
        from .files import sha256_file
        from .measure_folder import manifest_sha256
        manifest = manifest_sha256({r: sha256_file(f) for r, f in files.items()})
        if store.has_capture(wid, manifest):
            return ImportResult(folder, "skipped", "already imported", wid)
        saved = store.save_measurement(wid, mdir, visited_at=doc["visited_at"], device=doc.get("device"),
                                       source={"kind": "session", "session_id": doc.get("id"),
                                               "operator": doc.get("operator")},
                                       extra_files=extra, actor=actor, reason="imported from a session folder")
        for obs in doc.get("observations") or []:
            store.add_observation(saved.visit_id, actor=actor, **obs)
        return ImportResult(folder, "imported", "", wid, saved.visit_id, saved.measurement_id)
    except (WoundviewError, InputError, StoreError, OSError, TypeError) as exc:
        log.warning("session %s not imported: %s", folder, exc)
        return ImportResult(folder, "failed", str(exc))


def import_sessions(store: Store, root: str | Path, *, actor: Actor | None = None) -> list[ImportResult]:
    """Import every folder under ``root`` (itself included) that holds a ``session.json``."""
    root = Path(root)
    folders = sorted({p.parent for p in root.rglob("session.json")})
    return [import_session(store, f, actor=actor) for f in folders]
