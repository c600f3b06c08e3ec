"""The clinical records of the store: patients, their wounds, the wounds' visits, what the clinician observed
at a visit (undermining, tunnelling, tissue, exudate), and erasing a patient.

:class:`PatientsMixin` is one part of :class:`woundview.records.store.Store`; it relies on these members of
the store: ``_read()``, ``_write()``, ``_dicts()``, ``_audit()``, ``actor``, ``files``, ``engine``, ``dialect``.
"""

from __future__ import annotations

import secrets
from collections.abc import Sequence
from datetime import datetime
from typing import Any

import sqlalchemy as sa

from ..errors import InputError, StoreError
from . import models as m
from .base import Actor, _utcnow, patient_folder, to_utc_naive
from .identifiers import check_identifier

CLOCK_REFERENCES = ("head", "heel")
EXUDATE_AMOUNTS = ("none", "scant", "small", "moderate", "large")
EXUDATE_TYPES = ("serous", "serosanguineous", "sanguineous", "purulent", "seropurulent")
TISSUE_TYPES = ("epithelial", "granulation", "slough", "necrotic", "eschar", "hypergranulation", "other")


class PatientsMixin:
    """Patients, wounds, visits, observations; deleting a patient."""

    # -- patients, wounds, visits ---------------------------------------------------------------
    def create_patient(
        self,
        *,
        pseudonym: str | None = None,
        name: str | None = None,
        external_ref: str | None = None,
        birth_date: str | None = None,
        actor: Actor | None = None,
    ) -> int:
        """A patient known by a pseudonym (random unless given); name and record number are optional."""
        pseudonym = check_identifier("pseudonym", pseudonym or "P-" + secrets.token_hex(5).upper())
        with self._write() as conn:
            if conn.execute(sa.select(m.patients.c.id).where(m.patients.c.pseudonym == pseudonym)).first():
                raise StoreError(f"patient {pseudonym}: already in the store")
            pid = conn.execute(
                m.patients.insert().values(
                    pseudonym=pseudonym,
                    name=name,
                    external_ref=external_ref,
                    birth_date=birth_date,
                    created_at=_utcnow(),
                )
            ).inserted_primary_key[0]
            self._audit(conn, "create_patient", actor, patient_id=pid)
        return int(pid)

    def find_patient(self, pseudonym: str) -> int | None:
        with self._read() as conn:
            r = conn.execute(sa.select(m.patients.c.id).where(m.patients.c.pseudonym == pseudonym)).first()
        return None if r is None else int(r[0])

    def patient(self, patient_id: int) -> dict[str, Any]:
        with self._read() as conn:
            r = conn.execute(sa.select(m.patients).where(m.patients.c.id == patient_id)).mappings().first()
        if r is None:
            raise StoreError(f"patient {patient_id}: not in the store")
        return dict(r)

    def add_wound(
        self,
        patient_id: int,
        body_site: str,
        *,
        label: str | None = None,
        clock_reference: str = "head",
        body_site_code: str | None = None,
        head_direction: Sequence[float] | None = None,
        actor: Actor | None = None,
    ) -> int:
        """A wound at ``body_site``; ``clock_reference`` "head" (head at 12) or "heel" (on a foot, heel at 12)."""
        if clock_reference not in CLOCK_REFERENCES:
            raise InputError(f"clock reference {clock_reference!r}: expected one of {CLOCK_REFERENCES}")
        if not body_site or not body_site.strip():
            raise InputError("body site: expected a description such as 'left heel'")
        with self._write() as conn:
            if not conn.execute(sa.select(m.patients.c.id).where(m.patients.c.id == patient_id)).first():
                raise StoreError(f"patient {patient_id}: not in the store")
            n = conn.execute(
                sa.select(sa.func.count()).select_from(m.wounds).where(m.wounds.c.patient_id == patient_id)
            ).scalar()
            wid = conn.execute(
                m.wounds.insert().values(
                    patient_id=patient_id,
                    label=label or f"W{n + 1}",
                    body_site=body_site.strip(),
                    body_site_code=body_site_code,
                    clock_reference=clock_reference,
                    created_at=_utcnow(),
                    head_direction=None if head_direction is None else [float(v) for v in head_direction],
                )
            ).inserted_primary_key[0]
            self._audit(conn, "add_wound", actor, patient_id=patient_id, wound_id=wid)
        return int(wid)

    def wound(self, wound_id: int) -> dict[str, Any]:
        with self._read() as conn:
            r = conn.execute(sa.select(m.wounds).where(m.wounds.c.id == wound_id)).mappings().first()
        if r is None:
            raise StoreError(f"wound {wound_id}: not in the store")
        return dict(r)

    def wounds_of(self, patient_id: int) -> list[dict[str, Any]]:
        return self._dicts(sa.select(m.wounds).where(m.wounds.c.patient_id == patient_id).order_by(m.wounds.c.id))

    def add_visit(
        self,
        wound_id: int,
        visited_at: datetime | str | None = None,
        *,
        operator_id: int | None = None,
        note: str | None = None,
        actor: Actor | None = None,
    ) -> int:
        with self._write() as conn:
            w = self._wound_row(conn, wound_id)
            vid = self._insert_visit(conn, w, visited_at, operator_id, note, actor)
        return vid

    def _wound_row(self, conn, wound_id: int):
        w = conn.execute(
            sa.select(m.wounds.c.id, m.wounds.c.patient_id, m.patients.c.pseudonym)
            .join(m.patients, m.patients.c.id == m.wounds.c.patient_id)
            .where(m.wounds.c.id == wound_id)
        ).first()
        if w is None:
            raise StoreError(f"wound {wound_id}: not in the store")
        return w

    def _insert_visit(self, conn, w, visited_at, operator_id, note, actor) -> int:
        vid = conn.execute(
            m.visits.insert().values(
                wound_id=w.id, visited_at=to_utc_naive(visited_at) or _utcnow(), operator_id=operator_id, note=note
            )
        ).inserted_primary_key[0]
        self._audit(conn, "add_visit", actor, patient_id=w.patient_id, wound_id=w.id, visit_id=int(vid))
        return int(vid)

    def visit(self, visit_id: int) -> dict[str, Any]:
        with self._read() as conn:
            r = conn.execute(sa.select(m.visits).where(m.visits.c.id == visit_id)).mappings().first()
        if r is None:
            raise StoreError(f"visit {visit_id}: not in the store")
        return dict(r)

    def visits_of(self, wound_id: int) -> list[dict[str, Any]]:
        return self._dicts(
            sa.select(m.visits).where(m.visits.c.wound_id == wound_id).order_by(m.visits.c.visited_at, m.visits.c.id)
        )

    # -- observations ---------------------------------------------------------------------------
    def add_observation(
        self,
        visit_id: int,
        *,
        undermining: Sequence[dict] = (),
        tunnelling: Sequence[dict] = (),
        tissue: dict[str, float] | None = None,
        exudate_amount: str | None = None,
        exudate_type: str | None = None,
        note: str | None = None,
        actor: Actor | None = None,
    ) -> int:
        """What the clinician saw that the camera cannot.

        ``undermining``: ``[{"depth_mm": 15, "from_clock": 12, "to_clock": 3}]``;
        ``tunnelling``: ``[{"depth_mm": 20, "clock": 6}]`` (clock positions 1–12,
        the wound's clock reference); ``tissue``: percentages by type summing to ≤ 100.
        """
        und = [_check_clock_item(u, ("from_clock", "to_clock"), "undermining") for u in undermining]
        tun = [_check_clock_item(t, ("clock",), "tunnelling") for t in tunnelling]
        tissue = dict(tissue or {})
        for k, v in tissue.items():
            if k not in TISSUE_TYPES:
                raise InputError(f"tissue type {k!r}: expected one of {TISSUE_TYPES}")
            if not (0 <= float(v) <= 100):
                raise InputError(f"tissue {k}: expected a percentage 0–100, got {v!r}")
        if sum(float(v) for v in tissue.values()) > 100.0 + 1e-6:
            raise InputError(f"tissue percentages add up to {sum(tissue.values())}, more than 100")
        if exudate_amount is not None and exudate_amount not in EXUDATE_AMOUNTS:
            raise InputError(f"exudate amount {exudate_amount!r}: expected one of {EXUDATE_AMOUNTS}")
        if exudate_type is not None and exudate_type not in EXUDATE_TYPES:
            raise InputError(f"exudate type {exudate_type!r}: expected one of {EXUDATE_TYPES}")
        a = actor or self.actor
        with self._write() as conn:
            v = conn.execute(
                sa.select(m.visits.c.wound_id, m.wounds.c.patient_id)
                .join(m.wounds, m.wounds.c.id == m.visits.c.wound_id)
                .where(m.visits.c.id == visit_id)
            ).first()
            if v is None:
                raise StoreError(f"visit {visit_id}: not in the store")
            oid = conn.execute(
                m.observations.insert().values(
                    visit_id=visit_id,
                    created_at=_utcnow(),
                    created_by=a.username,
                    undermining=und,
                    tunnelling=tun,
                    tissue={k: float(v_) for k, v_ in tissue.items()},
                    exudate_amount=exudate_amount,
                    exudate_type=exudate_type,
                    note=note,
                )
            ).inserted_primary_key[0]
            self._audit(
                conn,
                "add_observation",
                actor,
                patient_id=v.patient_id,
                wound_id=v.wound_id,
                visit_id=visit_id,
                observation_id=int(oid),
            )
        return int(oid)

    def observations(self, visit_id: int) -> list[dict[str, Any]]:
        return self._dicts(
            sa.select(m.observations).where(m.observations.c.visit_id == visit_id).order_by(m.observations.c.id)
        )

    # -- deletion -------------------------------------------------------------------------------
    def delete_patient(self, patient_id: int, *, actor: Actor | None = None) -> dict[str, int]:
        """Delete every row and file of the patient; the audit log keeps only who did it and the counts.

        Rows go in one transaction; the patient's file folder is removed after
        the commit (a crash in between is finished by the next reconcile, which
        removes folders of patients that no longer exist).  On SQLite the WAL
        is then checkpointed and truncated, and ``secure_delete`` has zeroed the
        freed pages, so the data are gone from the database files too.
        Backups made before migrations (``backups/``) are not touched.
        """
        with self._write() as conn:
            p = conn.execute(sa.select(m.patients.c.pseudonym).where(m.patients.c.id == patient_id)).first()
            if p is None:
                raise StoreError(f"patient {patient_id}: not in the store")
            wids = sa.select(m.wounds.c.id).where(m.wounds.c.patient_id == patient_id)
            vids = sa.select(m.visits.c.id).where(m.visits.c.wound_id.in_(wids))
            cids = sa.select(m.captures.c.id).where(m.captures.c.visit_id.in_(vids))
            counts = {
                "wounds": conn.execute(sa.select(sa.func.count()).select_from(wids.subquery())).scalar(),
                "visits": conn.execute(sa.select(sa.func.count()).select_from(vids.subquery())).scalar(),
                "captures": conn.execute(sa.select(sa.func.count()).select_from(cids.subquery())).scalar(),
            }
            counts["observations"] = conn.execute(
                m.observations.delete().where(m.observations.c.visit_id.in_(vids))
            ).rowcount
            # rows that point at measurements go first (the visit's current version, a version's files)
            conn.execute(m.visits.update().where(m.visits.c.id.in_(vids)).values(current_measurement_id=None))
            counts["files"] = conn.execute(
                m.capture_files.delete().where(m.capture_files.c.capture_id.in_(cids))
            ).rowcount
            counts["measurements"] = conn.execute(
                m.measurements.delete().where(m.measurements.c.visit_id.in_(vids))
            ).rowcount
            conn.execute(m.captures.delete().where(m.captures.c.visit_id.in_(vids)))
            conn.execute(m.visits.delete().where(m.visits.c.wound_id.in_(wids)))
            conn.execute(m.wounds.delete().where(m.wounds.c.patient_id == patient_id))
            conn.execute(m.patients.delete().where(m.patients.c.id == patient_id))
            self._audit(conn, "delete_patient", actor, patient_id=patient_id, **{k: int(v) for k, v in counts.items()})
        self.files.remove_tree(patient_folder(patient_id))
        if (self.files.root / p.pseudonym).exists():  # a store not yet migrated
            self.files.remove_tree(p.pseudonym)
        if self.dialect == "sqlite":
            with self.engine.connect() as conn:
                conn.exec_driver_sql("PRAGMA wal_checkpoint(TRUNCATE)")
        return {k: int(v) for k, v in counts.items()}


def _check_clock_item(item: dict, clock_keys: tuple[str, ...], what: str) -> dict:
    if not isinstance(item, dict):
        raise InputError(f"{what}: expected an object with depth_mm and {', '.join(clock_keys)}")
    out = {}
    try:
        depth = float(item["depth_mm"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{what}: depth_mm missing or not a number in {item!r}") from exc
    if not (0 <= depth < 1000):
        raise InputError(f"{what}: depth_mm {depth} out of range")
    out["depth_mm"] = depth
    for k in clock_keys:
        v = item.get(k)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not (1 <= v <= 12) or v != int(v):
            raise InputError(
                f"{what}: {k} must be a clock position 1–12 (12 = toward the head, or the heel on a foot), got {v!r}"
            )
        out[k] = int(v)
    return out
