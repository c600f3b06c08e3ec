"""What every part of the records store shares: who acts (:class:`Actor`), one transaction (:class:`_Tx`),
times kept as naive UTC, and a patient's folder in the file store.

Below :mod:`woundview.records.store` and its topic modules (each imports this one, none imports the store).
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timezone

import sqlalchemy as sa

from ..errors import InputError


@dataclass(frozen=True)
class Actor:
    """Who does something, for the audit log: the operator's user name, role and where from."""

    username: str = "system"
    role: str = "system"
    origin: str = "local"


def _utcnow() -> datetime:
    return datetime.now(timezone.utc).replace(tzinfo=None)


def to_utc_naive(t: datetime | str | None) -> datetime | None:
    """Aware datetimes are converted to UTC; naive ones are taken as UTC; ISO strings are parsed."""
    if t is None:
        return None
    if isinstance(t, str):
        try:
            t = datetime.fromisoformat(t.replace("Z", "+00:00"))
        except ValueError as exc:
            raise InputError(f"time {t!r}: expected an ISO 8601 date-time") from exc
    if t.tzinfo is not None:
        t = t.astimezone(timezone.utc).replace(tzinfo=None)
    return t


def as_utc(t: datetime | None) -> datetime | None:
    return None if t is None else t.replace(tzinfo=timezone.utc)


def patient_folder(patient_id: int) -> str:
    """The file store folder of a patient: named by its row id, never by an identifier (issue 13)."""
    return f"+p{int(patient_id)}"


class _Tx:
    """``with store._write() as conn:`` — one transaction, committed on success, rolled back on error."""

    def __init__(self, engine: sa.Engine, *, write: bool) -> None:
        self.engine, self.write = engine, write

    def __enter__(self) -> sa.Connection:
        self.conn = self.engine.connect()
        if self.write:
            self.conn = self.conn.execution_options(woundview_write=True)
        self.tx = self.conn.begin()
        return self.conn

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                self.tx.commit()
            else:
                self.tx.rollback()
        finally:
            self.conn.close()
