"""The app's side of the records store: sign-in, saving results as visits, reopening, history, exports, audit.

:class:`AppRecords` wraps a :class:`woundview.records.Store` (``open_store(--data DIR)``)
with what the screens need; nothing here imports viser.  Every action is
done as the signed-in operator's :class:`~woundview.records.Actor` (name, role,
the client's address), so the store's audit log says who did what from where.
"""

from __future__ import annotations

import logging
import math
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import InputError, WoundviewError
from ..export import export_from_store
from ..io import write_keyframe_images
from ..records.importer import UNKNOWN_SITE
from ..records.versions import APP_VERSION_RE  # the store's one pattern of an old save's reason
from ..types import MEASUREMENT_KEYS

log = logging.getLogger(__name__)

EXPORT_FORMATS = {  # format → (file suffix, MIME type)
    "report": (".html", "text/html"),
    "pdf": (".pdf", "application/pdf"),
    "fhir": (".fhir.json", "application/fhir+json"),
    "csv": (".csv", "text/csv"),
    "json": (".json", "application/json"),
    "ply": (".ply", "application/octet-stream"),
    "glb": (".glb", "model/gltf-binary"),
}
#: roles that may save, correct, export; a ``viewer`` account only looks
WRITE_ROLES = ("admin", "clinician", "operator")


@dataclass
class VersionRow:
    """One stored version, for the History tab's versions side by side."""

    visit_id: int
    visited_at: str
    version: int
    label: str
    current: bool
    pipeline: str | None  # the re-analysis fingerprint; None: the version as first measured or corrected
    of_version: int | None  # the version a re-analysis re-ran
    status: str
    values: dict
    statuses: dict
    base_area_mm2: float | None = None
    base_sdc_mm2: float | None = None


@dataclass
class VisitRow:
    visit_id: int
    wound_id: int
    patient: str
    wound: str
    visited_at: str
    versions: int

    @property
    def label(self) -> str:
        return f"{self.patient} / {self.wound} — {self.visited_at}"


def refusal_text(username: str, st) -> str:
    """What the sign-in says after a wrong PIN or a refused attempt (the same for names that are not accounts)."""
    if st.locked:
        return (
            f"Too many wrong PINs: {username} is locked. An admin unlocks it on the server computer with "
            f"`woundview users unlock {username}`."
        )
    if st.wait_s > 0:
        return f"Wrong operator name or PIN. Too many tries: wait {math.ceil(st.wait_s)} s before the next one."
    return "Wrong operator name or PIN."


def _stored_number(v) -> int:
    """A saved version's number in the store (a visit saved before schema 3 numbers its versions its own way)."""
    n = getattr(v, "store_version", None)
    return int(n) if n is not None else int(v.number)


class AppRecords:
    def __init__(self, store: Any) -> None:
        self.store = store

    @classmethod
    def open(cls, data_dir: Path, database_url: str | None = None, shared_group: str | None = None) -> AppRecords:
        """Open the store in ``data_dir`` and import the app's session folders from before it (idempotent)."""
        from ..records import Actor, import_sessions, open_store

        store = open_store(
            data_dir,
            database_url,
            actor=Actor("woundview serve", "system", "local"),
            verify="exists",
            shared_group=shared_group,
        )
        rep = store.last_reconcile
        if rep is not None and not rep.ok:
            log.error("records store: %s", rep.summary())
        sessions = Path(data_dir) / "sessions"
        if sessions.is_dir():
            results = import_sessions(store, sessions)
            done = sum(r.status == "imported" for r in results)
            failed = [r for r in results if r.status == "failed"]
            if done or failed:
                log.warning(
                    "imported %d session folder(s) into the records store; %d failed%s",
                    done,
                    len(failed),
                    "".join(f"\n  {r.folder}: {r.message}" for r in failed),
                )
        return cls(store)

    def close(self) -> None:
        self.store.close()

    # -- accounts -------------------------------------------------------------------------------
    def has_operators(self) -> bool:
        import sqlalchemy as sa

        from ..records import models as m

        with self.store.engine.connect() as conn:
            return conn.execute(sa.select(sa.func.count()).select_from(m.operators)).scalar() > 0

    def sign_in(self, username: str, pin: str, origin: str) -> tuple[Any | None, str]:
        """(actor or None, message).  With no account in the store yet, the first sign-in creates an admin.

        The store's login policy applies (per account, whatever the connection): a growing wait after 5
        wrong PINs, at most 10 answered in 15 minutes, a lock after 30 until ``woundview users unlock``."""
        from ..records import Actor

        username, pin = username.strip(), pin.strip()
        if not username or not pin:
            return None, "Enter your operator name and PIN."
        if len(username) > 80 or len(pin) > 64:
            return None, "Wrong operator name or PIN."
        created = False
        if not self.has_operators():
            if len(pin) < 4:
                return None, "The first account needs a PIN of at least 4 characters."
            self.store.create_operator(username, pin, "admin", actor=Actor(username, "admin", origin))
            created = True
        res = self.store.sign_in(username, pin, origin=origin)
        actor, st = res.actor, res.state
        if actor is None:
            return None, refusal_text(username, st)
        what = "Created the first account (admin) and signed in" if created else "Signed in"
        return actor, f"{what} as {actor.username} ({actor.role})."

    def add_operator(self, username: str, pin: str, role: str, actor: Any) -> str:
        if actor is None or actor.role != "admin":
            raise InputError("only an admin can add operator accounts")
        if len(pin.strip()) < 4:
            raise InputError("PIN: at least 4 characters")
        self.store.create_operator(username.strip(), pin.strip(), role, actor=actor)
        return f"Account {username.strip()} ({role}) added."

    def log(self, action: str, actor: Any, *, wound_id: int | None = None, **detail) -> None:
        try:
            self.store.log_action(action, actor=actor, wound_id=wound_id, **detail)
        except Exception:
            log.exception("could not write the audit row for %s", action)

    # -- saving -----------------------------------------------------------------------------------
    def save(
        self,
        versions: list,
        shown: int,
        patient: str,
        wound: str,
        capture,
        actor: Any,
        *,
        device: dict | None = None,
        source: str = "",
        visit_id: int | None = None,
        stored: int = 0,
    ) -> tuple[int, int]:
        """Every version as one visit and one capture, numbered as the app numbers them (version N of the app is
        version N in the store), with the shown one the visit's current version (audited); → (wound id, visit id).

        ``visit_id``/``stored``: the visit these versions were saved into before and how many of them it holds:
        only the later ones are added (to its capture), and the current version is set to the shown one."""
        from ..records.store import NewVersion

        store = self.store
        if visit_id is not None:
            wid = int(store.visit(visit_id)["wound_id"])
            rows = store.measurement_versions(visit_id)
            if len(rows) != stored:
                raise WoundviewError(f"visit {visit_id} holds {len(rows)} versions, the app {stored}: not saved again")
            new = versions[stored:]
            if not new:
                store.set_current_version(visit_id, _stored_number(versions[shown]), actor=actor)
                return wid, visit_id
        else:
            pid = store.find_patient(patient)
            if pid is None:
                pid = store.create_patient(pseudonym=patient, actor=actor)
            wid = next((w["id"] for w in store.wounds_of(pid) if w["label"] == wound), None)
            if wid is None:
                wid = store.add_wound(pid, UNKNOWN_SITE, label=wound, actor=actor)
            new, rows = versions, []
        capture_id = rows[0]["capture_id"] if rows else None
        with tempfile.TemporaryDirectory(prefix="woundview-save-", dir=store.data_dir) as tmp:
            tmp = Path(tmp)
            todo, shared = [], {}
            for v in new:
                folder = tmp / f"v{v.number}"
                v.result.write(folder)
                extra = write_keyframe_images(v.view.keyframes, v.view.intrinsics, folder)
                todo.append(NewVersion(folder, v.label, extra))
            if capture is not None and capture_id is None:  # the raw frames, stored once for every version
                from ..sources.folder import write_capture_folder

                write_capture_folder(capture, tmp / "capture", masks=False)
                shared = {p.relative_to(tmp).as_posix(): p for p in sorted((tmp / "capture").rglob("*")) if p.is_file()}
            cur = shown - stored if shown >= stored else None
            saved = store.save_visit(
                wid,
                todo,
                current=cur,
                visit_id=visit_id,
                capture_id=capture_id,
                device=device,
                source={"kind": "woundview serve", "source": source},
                capture_files=shared,
                actor=actor,
            )
            visit_id = saved[0].visit_id
            for v, sv in zip(new, saved):
                v.store_version = sv.version
        if shown < stored:
            store.set_current_version(visit_id, _stored_number(versions[shown]), actor=actor)
        return wid, visit_id

    # -- reopening --------------------------------------------------------------------------------
    def visits(self, limit: int = 200) -> list[VisitRow]:
        import sqlalchemy as sa

        from ..records import models as m

        q = (
            sa.select(
                m.visits.c.id,
                m.visits.c.wound_id,
                m.visits.c.visited_at,
                m.wounds.c.label,
                m.patients.c.pseudonym,
                sa.select(sa.func.count())
                .where(m.measurements.c.visit_id == m.visits.c.id)
                .scalar_subquery()
                .label("n"),
            )
            .join(m.wounds, m.wounds.c.id == m.visits.c.wound_id)
            .join(m.patients, m.patients.c.id == m.wounds.c.patient_id)
            .order_by(m.visits.c.visited_at.desc(), m.visits.c.id.desc())
            .limit(limit)
        )
        with self.store.engine.connect() as conn:
            rows = conn.execute(q).all()
        return [
            VisitRow(
                int(r.id),
                int(r.wound_id),
                r.pseudonym,
                r.label or f"wound {r.wound_id}",
                r.visited_at.strftime("%Y-%m-%d %H:%M"),
                int(r.n),
            )
            for r in rows
            if r.n
        ]

    def version_folders(self, visit_id: int, work: Path) -> list[tuple[dict, Path]]:
        """Each stored version of a visit copied into ``work/v<version>`` (checked against its SHA-256)."""
        from ..records.files import sha256_file

        out = []
        for row in self.store.measurement_versions(visit_id):
            row["app_version"] = self._app_version(row)
            folder = Path(work) / f"v{row['version']}"
            if folder.exists():
                shutil.rmtree(folder)
            files = self.store.measurement_files(row["id"]) if row["capture_id"] is not None else {}
            for role, (path, digest) in files.items():
                if role.startswith("capture/"):
                    continue
                if not path.is_file() or sha256_file(path) != digest:
                    raise WoundviewError(f"{path}: missing or damaged (SHA-256 differs from the record)")
                dest = folder / path.name if "/" not in role else folder / role
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(path, dest)
            out.append((row, folder))
        return out

    def _app_version(self, row: dict) -> int | None:
        """The number the app gave this version when it was saved (the automatic one is 1), or None.

        The store numbers a visit's versions in the order they were saved, and the app saves the shown
        version last (so it is the visit's current), so the store's number is not the app's: the app's
        is kept in the capture's ``source`` (``app_version``) and in the reason (``app version N: …``)."""
        source = None
        if row.get("capture_id") is not None:
            try:
                source = self.store.capture(row["capture_id"]).get("source")
            except WoundviewError:
                source = None
        n = source.get("app_version") if isinstance(source, dict) else None
        if n is None:
            m = APP_VERSION_RE.match(row.get("reason") or "")
            n = m.group(1) if m else None
        try:
            return int(n) if n is not None else None
        except (TypeError, ValueError):
            return None

    @staticmethod
    def app_label(row: dict) -> str:
        """The label a stored version is shown with (:func:`woundview.records.versions.version_label`)."""
        from ..records.store import version_label

        return version_label(row.get("reason"))

    def current_version(self, visit_id: int) -> int | None:
        """The store's number of the visit's current version."""
        row = self.store.current_measurement(visit_id)
        return None if row is None else int(row["version"])

    def wound_of_visit(self, visit_id: int) -> int:
        return int(self.store.visit(visit_id)["wound_id"])

    def visit_mesh(self, visit_id: int) -> tuple[Any, Any]:
        """(surface, wound bed or None) of a visit's current version, each checked against its SHA-256 (the
        side-by-side view of two visits); a visit saved without a wound-bed mesh has None for it."""
        from ..types import Mesh

        mesh = Mesh.load_ply(self.store.mesh_file(visit_id))
        try:
            bed = Mesh.load_ply(self.store.mesh_file(visit_id, "wound_bed"))
        except Exception:
            bed = None
        return mesh, bed

    # -- history and exports ------------------------------------------------------------------------
    def history(self, wound_id: int):
        return self.store.wound_history(wound_id)

    def version_rows(self, wound_id: int) -> list[VersionRow]:
        """Every version of every visit of the wound that holds more than one (oldest visit first, each visit's
        versions in order): the History tab's old-pipeline-against-new table."""
        from ..reanalysis.summary import status_of
        from ..records.store import version_label

        out = []
        for visit in self.store.visits_of(wound_id):
            rows = self.store.measurement_versions(visit["id"])
            if len(rows) < 2:
                continue
            cur = self.store.current_measurement(visit["id"])
            by_id = {r["id"]: r for r in rows}
            for r in rows:
                ra = (r["parameters"] or {}).get("reanalysis") if isinstance(r["parameters"], dict) else None
                base = None
                if isinstance(ra, dict) and ra.get("of_measurement_id") in by_id:
                    base = by_id[ra["of_measurement_id"]]
                doc = r["document"] if isinstance(r["document"], dict) else {}
                out.append(
                    VersionRow(
                        visit_id=int(visit["id"]),
                        visited_at=visit["visited_at"].strftime("%Y-%m-%d"),
                        version=int(r["version"]),
                        label=version_label(r["reason"]),
                        current=cur is not None and cur["id"] == r["id"],
                        pipeline=(ra.get("fingerprint") if isinstance(ra, dict) else None),
                        of_version=None if base is None else int(base["version"]),
                        status=str(r["quality_status"]),
                        values={k: r.get(k) for k in MEASUREMENT_KEYS},
                        statuses={k: status_of(doc, k) for k in MEASUREMENT_KEYS},
                        base_area_mm2=None if base is None else base.get("area_mm2"),
                        base_sdc_mm2=None if base is None else base.get("area_sdc_mm2"),
                    )
                )
        return out

    def export(
        self, wound_id: int, fmt: str, actor: Any, *, deidentify: bool = False, visit_id: int | None = None
    ) -> tuple[str, bytes]:
        """(file name, content) of ``wound:ID`` in ``fmt`` (audited by the store); ``visit_id``: of that visit
        (its current version, the trend up to it) — the PDF for the chart of the visit shown.

        A de-identified export's file name carries no identifier either (neither the patient's nor the
        wound's label, nor a row id): ``deidentified_<random>_<format><suffix>``."""
        import secrets

        if fmt not in EXPORT_FORMATS:
            raise InputError(f"export format {fmt!r}: expected one of {', '.join(EXPORT_FORMATS)}")
        suffix, _ = EXPORT_FORMATS[fmt]
        if deidentify:
            name = f"deidentified_{secrets.token_hex(4)}_{fmt}{suffix}"
        else:
            w = self.store.wound(wound_id)
            p = self.store.patient(w["patient_id"])
            name = f"{p['pseudonym']}_{w['label'] or wound_id}_{fmt}{suffix}".replace("/", "_")
        with tempfile.TemporaryDirectory(prefix="woundview-export-") as tmp:
            if visit_id is not None and self.wound_of_visit(visit_id) != wound_id:
                raise InputError(f"visit {visit_id} is not a visit of wound {wound_id}")
            ref = f"visit:{visit_id}" if visit_id is not None else f"wound:{wound_id}"
            path = export_from_store(self.store, ref, fmt, Path(tmp) / name, deidentify=deidentify, actor=actor)
            return name, Path(path).read_bytes()
