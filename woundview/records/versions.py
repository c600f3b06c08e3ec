"""Saving measurement versions: a ``woundview measure`` folder as a new visit or a new version of one, several
versions of one sweep in one transaction, corrections (a new version that supersedes one), and which version
is a visit's current one; :func:`version_label`, the words a version is shown with.

:class:`VersionsMixin` is one part of :class:`woundview.records.store.Store`; it relies on these members of
the store: ``_read()``, ``_write()``, ``_audit()``, ``actor``, ``files``, and ``_wound_row()``,
``_insert_visit()`` (:class:`woundview.records.patients.PatientsMixin`).
"""

from __future__ import annotations

import json
import re
import secrets
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import sqlalchemy as sa

from ..errors import InputError, StoreError
from ..types import MEASUREMENT_KEYS
from . import models as m
from .base import Actor, _utcnow, patient_folder
from .measure_folder import manifest_sha256, read_measure_folder, validate_measurements


@dataclass(frozen=True)
class NewVersion:
    """One version to save: a ``woundview measure`` output folder, why it exists (the app's label), more files."""

    folder: Path
    reason: str = "measured"
    extra_files: dict[str, Path] | None = None
    parameters: dict | None = None
    algorithm_version: str | None = None  # None: the document's own (``versions.woundview``)


@dataclass(frozen=True)
class Saved:
    visit_id: int
    capture_id: int | None
    measurement_id: int
    version: int


class VersionsMixin:
    """Saving, correcting and choosing the current measurement version of a visit."""

    # -- measurements ---------------------------------------------------------------------------
    def save_measurement(
        self,
        wound_id: int,
        measure_dir: str | Path,
        *,
        visit_id: int | None = None,
        visited_at: datetime | str | None = None,
        device: dict | None = None,
        source: dict | None = None,
        extra_files: dict[str, Path] | None = None,
        parameters: dict | None = None,
        reason: str | None = None,
        capture_id: int | None = None,
        make_current: bool = True,
        algorithm_version: str | None = None,
        actor: Actor | None = None,
    ) -> Saved:
        """Store a ``woundview measure`` output folder as a new visit (or a new version in ``visit_id``).

        Files first (each atomically, SHA-256 recorded), then one transaction
        with the visit, capture, file rows, measurement version and audit row.
        ``capture_id``: the version is of that capture (another outline of the same sweep) instead of a new
        one.  ``make_current``: the new version becomes the visit's current one (audited).
        """
        extra = dict(extra_files or {})
        shared = {r: p for r, p in extra.items() if r.startswith("capture/")}
        own = {r: p for r, p in extra.items() if not r.startswith("capture/")}
        saved = self.save_visit(
            wound_id,
            [NewVersion(Path(measure_dir), reason or "measured", own, parameters, algorithm_version)],
            current=0 if make_current else None,
            visit_id=visit_id,
            capture_id=capture_id,
            visited_at=visited_at,
            device=device,
            source=source,
            capture_files=shared,
            actor=actor,
        )
        return saved[0]

    def save_visit(
        self,
        wound_id: int,
        versions: Sequence[NewVersion],
        *,
        current: int | None,
        visit_id: int | None = None,
        capture_id: int | None = None,
        visited_at: datetime | str | None = None,
        device: dict | None = None,
        source: dict | None = None,
        capture_files: dict[str, Path] | None = None,
        actor: Actor | None = None,
    ) -> list[Saved]:
        """Several versions of one sweep (the app's automatic result and its corrections) as one capture of one
        visit, numbered in the order given, with ``versions[current]`` the visit's current version — all in one
        transaction (files first), so the store holds exactly what the app showed or nothing.

        ``visit_id``/``capture_id``: add the versions to that visit (and capture) instead of new ones.
        ``capture_files``: files of the sweep itself (raw frames, role ``capture/…``), stored once for all its
        versions.  ``current`` None: the visit's current version stays (a new visit: its last version)."""
        if not versions:
            raise InputError("save: no measurement version given")
        if current is not None and not 0 <= current < len(versions):
            raise InputError(f"save: current version {current + 1} is not among the {len(versions)} given")
        with self._read() as conn:
            w = self._wound_row(conn, wound_id)
            if capture_id is not None:
                cap = conn.execute(
                    sa.select(m.captures.c.folder, m.captures.c.visit_id).where(m.captures.c.id == capture_id)
                ).first()
                if cap is None:
                    raise StoreError(f"capture {capture_id}: not in the store")
                if visit_id is not None and cap.visit_id != visit_id:
                    raise StoreError(f"capture {capture_id} belongs to visit {cap.visit_id}, not visit {visit_id}")
                visit_id = int(cap.visit_id)
        cap_folder = cap.folder if capture_id is not None else f"{patient_folder(w.patient_id)}/{secrets.token_hex(8)}"
        shared_rows = [
            self._put_file(role, Path(p), f"{cap_folder}/{role}") for role, p in sorted((capture_files or {}).items())
        ]
        prepared = []
        for i, v in enumerate(versions):
            # the first version of a new capture keeps the layout of a one-version capture (its files at the top)
            sub = cap_folder if (capture_id is None and i == 0) else f"{cap_folder}/{secrets.token_hex(4)}"
            prepared.append(self._put_version_files(v, sub))
        with self._write() as conn:
            w = self._wound_row(conn, wound_id)  # it may have been deleted meanwhile
            new_visit = visit_id is None
            if visit_id is None:
                visit_id = self._insert_visit(conn, w, visited_at, None, None, actor)
            else:
                self._check_visit(conn, visit_id, wound_id)
            if capture_id is None:
                first_doc, first_rows = prepared[0][0], prepared[0][1]
                dev = device
                if dev is None:
                    dev = first_doc.get("device") if isinstance(first_doc.get("device"), dict) else None
                manifest = manifest_sha256({r["role"]: r["sha256"] for r in shared_rows + first_rows})
                capture_id = int(
                    conn.execute(
                        m.captures.insert().values(
                            visit_id=visit_id,
                            folder=cap_folder,
                            manifest_sha256=manifest,
                            device=dev,
                            source=source,
                            created_at=_utcnow(),
                        )
                    ).inserted_primary_key[0]
                )
                if shared_rows:
                    conn.execute(m.capture_files.insert(), [dict(r, capture_id=capture_id) for r in shared_rows])
            shared_hashes = {
                r["role"]: r["sha256"]
                for r in conn.execute(
                    sa.select(m.capture_files.c.role, m.capture_files.c.sha256).where(
                        m.capture_files.c.capture_id == capture_id, m.capture_files.c.measurement_id.is_(None)
                    )
                ).mappings()
            }
            out = []
            prior = conn.execute(sa.select(m.visits.c.current_measurement_id).where(m.visits.c.id == visit_id)).scalar()
            if prior is None and current is None and not new_visit:
                # a visit saved before current versions were recorded: its newest version is what it showed;
                # pinned (audited) so that a version added now does not become current by being newest
                newest = conn.execute(
                    sa.select(m.measurements.c.id)
                    .where(m.measurements.c.visit_id == visit_id)
                    .order_by(m.measurements.c.version.desc())
                    .limit(1)
                ).scalar()
                if newest is not None:
                    self._set_current(conn, visit_id, int(newest), actor, w=w, audit=True)
                    prior = int(newest)
            cur_index = current if current is not None else (len(versions) - 1 if prior is None else None)
            for i, (v, (doc, rows, params)) in enumerate(zip(versions, prepared)):
                version_sha = manifest_sha256({**shared_hashes, **{r["role"]: r["sha256"] for r in rows}})
                saved = self._insert_version(
                    conn,
                    visit_id,
                    capture_id,
                    doc,
                    version_sha,
                    parameters=params,
                    reason=v.reason or "measured",
                    supersedes=None,
                    actor=actor,
                    algorithm_version=v.algorithm_version,
                )
                conn.execute(
                    m.capture_files.insert(),
                    [dict(r, capture_id=capture_id, measurement_id=saved.measurement_id) for r in rows],
                )
                self._audit(
                    conn,
                    "save_measurement",
                    actor,
                    patient_id=w.patient_id,
                    wound_id=w.id,
                    visit_id=visit_id,
                    measurement_id=saved.measurement_id,
                    version=saved.version,
                    capture_sha256=version_sha,
                    current=(i == cur_index),
                )
                out.append(saved)
            if cur_index is not None:  # a new visit's first current version is audited in its save row
                self._set_current(conn, visit_id, out[cur_index].measurement_id, actor, w=w, audit=prior is not None)
        return out

    def _put_file(self, role: str, src: Path, rel: str) -> dict:
        digest, size = self.files.put(src, rel)
        return {"role": role, "relpath": rel, "sha256": digest, "size_bytes": size}

    def _put_version_files(self, v: NewVersion, sub: str) -> tuple[dict, list[dict], dict]:
        """One version's files into ``sub`` → (its measurements document as stored, file rows, parameters)."""
        folder = read_measure_folder(v.folder)
        files = dict(folder.files)
        for role, p in (v.extra_files or {}).items():
            files[role] = Path(p)
        rows = []
        for role, src in sorted(files.items()):
            try:
                name = src.relative_to(folder.path).as_posix()
            except ValueError:
                name = f"{role.replace('/', '_')}{src.suffix}"
            rows.append(self._put_file(role, src, f"{sub}/{name}"))
        # what is recorded is what was stored: parse the stored copy, not the source (which may change)
        stored_json = self.files.path(f"{sub}/measurements.json")
        doc = validate_measurements(json.loads(stored_json.read_text()), str(stored_json))
        parameters = dict(v.parameters or {})
        recon = next((r for r in rows if r["role"] == "reconstruction"), None)
        if recon is not None and "reconstruction" not in parameters:
            try:
                rj = json.loads(self.files.path(recon["relpath"]).read_text())
                parameters["reconstruction"] = {
                    k: rj.get(k)
                    for k in ("registration", "mesher", "reference_frame")
                    if isinstance(rj, dict) and k in rj
                }
            except (OSError, ValueError):
                pass
        return doc, rows, parameters

    # -- the current version --------------------------------------------------------------------
    def _set_current(
        self, conn, visit_id: int, measurement_id: int, actor: Actor | None, *, w=None, audit: bool = True
    ) -> None:
        row = conn.execute(
            sa.select(m.measurements.c.visit_id, m.measurements.c.version).where(m.measurements.c.id == measurement_id)
        ).first()
        if row is None or row.visit_id != visit_id:
            raise StoreError(f"measurement {measurement_id}: not a version of visit {visit_id}")
        before = conn.execute(sa.select(m.visits.c.current_measurement_id).where(m.visits.c.id == visit_id)).scalar()
        if before == measurement_id:
            return
        if w is None:
            w = conn.execute(
                sa.select(m.wounds.c.id, m.wounds.c.patient_id)
                .join(m.visits, m.visits.c.wound_id == m.wounds.c.id)
                .where(m.visits.c.id == visit_id)
            ).first()
        old_version = (
            None
            if before is None
            else conn.execute(sa.select(m.measurements.c.version).where(m.measurements.c.id == before)).scalar()
        )
        conn.execute(m.visits.update().where(m.visits.c.id == visit_id).values(current_measurement_id=measurement_id))
        if audit:
            self._audit(
                conn,
                "set_current_version",
                actor,
                patient_id=w.patient_id,
                wound_id=w.id,
                visit_id=visit_id,
                measurement_id=measurement_id,
                version=int(row.version),
                previous_version=old_version,
            )

    def set_current_version(self, visit_id: int, version: int, *, actor: Actor | None = None) -> int:
        """Make ``version`` the visit's current version (what history, reopening and exports show); audited.
        → its measurement id."""
        with self._write() as conn:
            mid = conn.execute(
                sa.select(m.measurements.c.id).where(
                    m.measurements.c.visit_id == visit_id, m.measurements.c.version == version
                )
            ).scalar()
            if mid is None:
                if conn.execute(sa.select(m.visits.c.id).where(m.visits.c.id == visit_id)).first() is None:
                    raise StoreError(f"visit {visit_id}: not in the store")
                raise StoreError(f"visit {visit_id}: no version {version}")
            self._set_current(conn, visit_id, int(mid), actor)
        return int(mid)

    def current_measurement(self, visit_id: int) -> dict[str, Any] | None:
        """The visit's current version (``visits.current_measurement_id``), None when it holds none."""
        with self._read() as conn:
            r = (
                conn.execute(
                    sa.select(m.measurements)
                    .join(m.visits, m.visits.c.current_measurement_id == m.measurements.c.id)
                    .where(m.visits.c.id == visit_id)
                )
                .mappings()
                .first()
            )
            if r is None:  # a visit saved by code that does not set it (none of ours): its newest version
                r = (
                    conn.execute(
                        sa.select(m.measurements)
                        .where(m.measurements.c.visit_id == visit_id)
                        .order_by(m.measurements.c.version.desc())
                        .limit(1)
                    )
                    .mappings()
                    .first()
                )
        return None if r is None else dict(r)

    def _check_visit(self, conn, visit_id: int, wound_id: int) -> None:
        v = conn.execute(sa.select(m.visits.c.wound_id).where(m.visits.c.id == visit_id)).first()
        if v is None:
            raise StoreError(f"visit {visit_id}: not in the store")
        if v[0] != wound_id:
            raise StoreError(f"visit {visit_id} belongs to wound {v[0]}, not wound {wound_id}")

    def _insert_version(
        self,
        conn,
        visit_id: int,
        capture_id: int | None,
        doc: dict,
        capture_sha: str | None,
        *,
        parameters: dict | None,
        reason: str,
        supersedes: int | None,
        actor: Actor | None,
        algorithm_version: str | None = None,
    ) -> Saved:
        a = actor or self.actor
        n = conn.execute(
            sa.select(sa.func.max(m.measurements.c.version)).where(m.measurements.c.visit_id == visit_id)
        ).scalar()
        version = int(n or 0) + 1
        versions = doc.get("versions") if isinstance(doc.get("versions"), dict) else {}
        params = dict(doc.get("parameters") or {}) if isinstance(doc.get("parameters"), dict) else {}
        params.update(parameters or {})
        unc = doc.get("uncertainty") or {}
        q = doc["quality"]
        mid = conn.execute(
            m.measurements.insert().values(
                visit_id=visit_id,
                capture_id=capture_id,
                version=version,
                supersedes_id=supersedes,
                created_at=_utcnow(),
                created_by=a.username,
                reason=reason,
                quality_status=q["status"],
                quality_reasons=list(q.get("reasons", [])),
                **{k: (None if doc.get(k) is None else float(doc[k])) for k in MEASUREMENT_KEYS},
                uncertainty={k: unc.get(k) for k in MEASUREMENT_KEYS},
                area_sdc_mm2=doc.get("area_sdc_mm2"),
                algorithm_version=algorithm_version or _first(versions, "woundview", "algorithm", "measure"),
                model_version=_first(versions, "segmentation_model", "model", "segmentation"),
                parameters=params,
                capture_sha256=capture_sha,
                document=doc,
            )
        ).inserted_primary_key[0]
        return Saved(visit_id, capture_id, int(mid), version)

    def correct_measurement(
        self,
        measurement_id: int,
        *,
        reason: str,
        values: dict[str, float | None] | None = None,
        uncertainty: dict[str, float | None] | None = None,
        area_sdc_mm2: float | None = None,
        quality: dict | None = None,
        parameters: dict | None = None,
        algorithm_version: str | None = None,
        actor: Actor | None = None,
    ) -> Saved:
        """A correction: a new version of the measurement carrying why, by whom and with which parameters."""
        if not reason or not reason.strip():
            raise InputError("correction: a reason is required")
        with self._write() as conn:
            old = (
                conn.execute(sa.select(m.measurements).where(m.measurements.c.id == measurement_id)).mappings().first()
            )
            if old is None:
                raise StoreError(f"measurement {measurement_id}: not in the store")
            doc = json.loads(json.dumps(old["document"]))
            for k, v in (values or {}).items():
                if k not in MEASUREMENT_KEYS:
                    raise InputError(f"correction: {k!r} is not a measurement (expected one of {MEASUREMENT_KEYS})")
                doc[k] = v
            if uncertainty:
                doc.setdefault("uncertainty", {}).update(uncertainty)
            if area_sdc_mm2 is not None:
                doc["area_sdc_mm2"] = area_sdc_mm2
            if quality is not None:  # without by_measure every number takes the corrected overall status
                doc["quality"] = {"status": quality.get("status"), "reasons": list(quality.get("reasons", []))}
                if quality.get("by_measure") is not None:
                    doc["quality"]["by_measure"] = quality["by_measure"]
            validate_measurements(doc, f"correction of measurement {measurement_id}")
            if doc["quality"]["status"] == "rejected":
                for k in MEASUREMENT_KEYS:
                    doc[k] = None
            params = dict(old["parameters"] or {})
            params.pop("reanalysis", None)  # numbers corrected by hand are no pipeline's output
            params.update(parameters or {})
            saved = self._insert_version(
                conn,
                old["visit_id"],
                old["capture_id"],
                doc,
                old["capture_sha256"],
                parameters=params,
                reason=reason.strip(),
                supersedes=measurement_id,
                actor=actor,
                algorithm_version=algorithm_version or old["algorithm_version"],
            )
            w = conn.execute(
                sa.select(m.wounds.c.id, m.wounds.c.patient_id)
                .join(m.visits, m.visits.c.wound_id == m.wounds.c.id)
                .where(m.visits.c.id == old["visit_id"])
            ).first()
            self._audit(
                conn,
                "correct_measurement",
                actor,
                patient_id=w.patient_id,
                wound_id=w.id,
                visit_id=old["visit_id"],
                measurement_id=saved.measurement_id,
                version=saved.version,
                supersedes=measurement_id,
                reason=reason.strip(),
            )
            self._set_current(conn, old["visit_id"], saved.measurement_id, actor, w=w)
        return saved


APP_VERSION_RE = re.compile(r"app version (\d+):")


def version_label(reason: str | None) -> str:
    """The words a version is shown with everywhere (the app, a reopened visit, exports): its reason, as the
    app saves it ("automatic", "added a region on image 1 …"); a version measured outside the app reads
    "automatic"; saves before schema 3 wrote "app version N: <label>"."""
    reason = (reason or "measured").strip()
    mt = APP_VERSION_RE.match(reason)
    label = reason[mt.end() :].strip() if mt else reason
    return "automatic" if label == "measured" else label


def _first(d: dict, *keys: str) -> str | None:
    for k in keys:
        if d.get(k) is not None:
            return str(d[k])
    return None
