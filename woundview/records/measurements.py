"""Reading what was saved: a measurement version, a visit's versions, the files of a capture or a version
(paths in the file store with their recorded SHA-256), a visit's mesh, captures, and a wound's history over
its visits (the current version of each).

:class:`MeasurementsMixin` is one part of :class:`woundview.records.store.Store`; it relies on these members
of the store: ``_read()``, ``_dicts()``, ``files``, and ``current_measurement()``
(:class:`woundview.records.versions.VersionsMixin`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import sqlalchemy as sa

from ..errors import StoreError
from ..types import QUALITY_STATUSES
from . import models as m
from .base import as_utc
from .history import HistoryPoint, WoundHistory, compute_history
from .measure_folder import manifest_sha256


class MeasurementsMixin:
    """Stored versions, their files and captures; a wound's history."""

    def measurement(self, measurement_id: int) -> dict[str, Any]:
        with self._read() as conn:
            r = conn.execute(sa.select(m.measurements).where(m.measurements.c.id == measurement_id)).mappings().first()
        if r is None:
            raise StoreError(f"measurement {measurement_id}: not in the store")
        return dict(r)

    def measurement_versions(self, visit_id: int) -> list[dict[str, Any]]:
        return self._dicts(
            sa.select(m.measurements).where(m.measurements.c.visit_id == visit_id).order_by(m.measurements.c.version)
        )

    def capture_files(self, capture_id: int) -> dict[str, tuple[Path, str]]:
        """role → (path in the file store, recorded SHA-256) of the capture and of the version it was first
        saved with (a capture holding several versions: :meth:`measurement_files` for each)."""
        with self._read() as conn:
            first = conn.execute(
                sa.select(sa.func.min(m.measurements.c.id)).where(m.measurements.c.capture_id == capture_id)
            ).scalar()
        return self._files(capture_id, first)

    def measurement_files(self, measurement_id: int) -> dict[str, tuple[Path, str]]:
        """role → (path, recorded SHA-256) of one version: its capture's own files (raw frames) and its own
        (measurements.json, meshes, masks); a correction made in the store has none of its own and shows the
        files of the version it supersedes."""
        with self._read() as conn:
            r = conn.execute(
                sa.select(m.measurements.c.capture_id, m.measurements.c.supersedes_id).where(
                    m.measurements.c.id == measurement_id
                )
            ).first()
            if r is None:
                raise StoreError(f"measurement {measurement_id}: not in the store")
            own, seen = measurement_id, set()
            while own is not None and own not in seen:  # the version whose files these numbers were made on
                seen.add(own)
                has = conn.execute(
                    sa.select(m.capture_files.c.id).where(m.capture_files.c.measurement_id == own).limit(1)
                ).first()
                if has is not None:
                    break
                own = conn.execute(sa.select(m.measurements.c.supersedes_id).where(m.measurements.c.id == own)).scalar()
        if r.capture_id is None:
            return {}
        return self._files(int(r.capture_id), own)

    def _files(self, capture_id: int, measurement_id: int | None) -> dict[str, tuple[Path, str]]:
        c = m.capture_files.c
        cond = c.measurement_id.is_(None)
        if measurement_id is not None:
            cond = sa.or_(cond, c.measurement_id == measurement_id)
        with self._read() as conn:
            rows = conn.execute(
                sa.select(c.role, c.relpath, c.sha256, c.measurement_id).where(c.capture_id == capture_id, cond)
            ).all()
        out = {r.role: (self.files.path(r.relpath), r.sha256) for r in rows if r.measurement_id is None}
        out.update({r.role: (self.files.path(r.relpath), r.sha256) for r in rows if r.measurement_id is not None})
        return out

    def mesh_file(self, visit_id: int, role: str = "mesh") -> Path:
        """The mesh (``mesh`` or ``wound_bed``) of a visit's current version, checked against its SHA-256.

        For the app's side-by-side view of two visits: ``Mesh.load_ply(store.mesh_file(v))``.
        """
        from .files import sha256_file

        row = self.current_measurement(visit_id)
        if row is None or row["capture_id"] is None:
            raise StoreError(f"visit {visit_id}: no stored capture")
        files = self.measurement_files(row["id"])
        if role not in files:
            raise StoreError(f"visit {visit_id}: no {role}.ply stored")
        path, digest = files[role]
        if not path.is_file() or sha256_file(path) != digest:
            raise StoreError(f"{path}: missing or damaged (SHA-256 differs from the record)")
        return path

    def capture(self, capture_id: int) -> dict[str, Any]:
        with self._read() as conn:
            r = conn.execute(sa.select(m.captures).where(m.captures.c.id == capture_id)).mappings().first()
        if r is None:
            raise StoreError(f"capture {capture_id}: not in the store")
        return dict(r)

    def has_capture(self, wound_id: int, manifest_sha256: str) -> bool:
        with self._read() as conn:
            return (
                conn.execute(
                    sa.select(m.captures.c.id)
                    .join(m.visits, m.visits.c.id == m.captures.c.visit_id)
                    .where(m.visits.c.wound_id == wound_id, m.captures.c.manifest_sha256 == manifest_sha256)
                ).first()
                is not None
            )

    def visit_with_capture_files(self, wound_id: int, manifest: str) -> int | None:
        """The visit of ``wound_id`` whose capture holds exactly these sweep files (``capture/…`` roles; the
        :func:`manifest_sha256` of role → SHA-256), or None."""
        c = m.capture_files.c
        with self._read() as conn:
            rows = conn.execute(
                sa.select(m.captures.c.id, m.captures.c.visit_id, c.role, c.sha256)
                .join(m.visits, m.visits.c.id == m.captures.c.visit_id)
                .join(m.capture_files, c.capture_id == m.captures.c.id)
                .where(m.visits.c.wound_id == wound_id, c.measurement_id.is_(None))
            ).all()
        by_capture: dict[int, tuple[int, dict[str, str]]] = {}
        for r in rows:
            by_capture.setdefault(int(r.id), (int(r.visit_id), {}))[1][r.role] = r.sha256
        for visit_id, hashes in by_capture.values():
            if manifest_sha256(hashes) == manifest:
                return visit_id
        return None

    # -- history --------------------------------------------------------------------------------
    def wound_history(self, wound_id: int) -> WoundHistory:
        """Area, depth and volume over the wound's visits (the current version of each), PAR and the rules."""
        mv = m.measurements.c
        q = (
            sa.select(
                m.visits.c.id.label("visit_id"),
                m.visits.c.visited_at,
                mv.id,
                mv.version,
                mv.quality_status,
                mv.quality_reasons,
                mv.area_mm2,
                mv.max_depth_mm,
                mv.volume_mm3,
                mv.length_mm,
                mv.width_mm,
                mv.uncertainty,
                mv.area_sdc_mm2,
                mv.document,
            )
            .join(m.measurements, mv.id == m.visits.c.current_measurement_id)
            .where(m.visits.c.wound_id == wound_id)
            .order_by(m.visits.c.visited_at, m.visits.c.id, mv.version)
        )
        with self._read() as conn:
            rows = conn.execute(q).all()
            if not rows and conn.execute(sa.select(m.wounds.c.id).where(m.wounds.c.id == wound_id)).first() is None:
                raise StoreError(f"wound {wound_id}: not in the store")
        points = []
        for r in rows:  # one row a visit: its current version
            u = r.uncertainty or {}
            points.append(
                HistoryPoint(
                    r.visit_id,
                    as_utc(r.visited_at),
                    r.id,
                    r.version,
                    r.quality_status,
                    list(r.quality_reasons or []),
                    r.area_mm2,
                    u.get("area_mm2"),
                    r.area_sdc_mm2,
                    r.max_depth_mm,
                    u.get("max_depth_mm"),
                    r.volume_mm3,
                    u.get("volume_mm3"),
                    r.length_mm,
                    r.width_mm,
                    area_status=_area_status(r.document, r.quality_status),
                )
            )
        return compute_history(points, wound_id)

    def latest_measurement(self, visit_id: int) -> dict[str, Any] | None:
        """The visit's current version (:meth:`current_measurement`; the name is older than the explicit one)."""
        return self.current_measurement(visit_id)


def _area_status(doc: Any, overall: str) -> str:
    """area_mm2's own status in a stored document (``quality.by_measure``); older documents: the overall one."""
    q = doc.get("quality") if isinstance(doc, dict) else None
    bm = q.get("by_measure") if isinstance(q, dict) else None
    a = bm.get("area_mm2") if isinstance(bm, dict) else None
    s = a.get("status") if isinstance(a, dict) else None
    return s if s in QUALITY_STATUSES else overall
