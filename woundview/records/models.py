"""The tables of the current schema (SQLAlchemy Core), as the migrations leave them.

The migrations in :mod:`woundview.records.migrations` are the truth about the
schema; these definitions are what the store's queries are written against,
and a test checks that a freshly migrated database has exactly these columns.

Times are stored as naive UTC ``DateTime`` (the store converts at its edge);
lengths in millimetre columns carry the unit in their name.
"""

from __future__ import annotations

import sqlalchemy as sa

from ..types import MEASUREMENT_KEYS

metadata = sa.MetaData()

#: the measurement columns, named as in ``measurements.json``
VALUE_COLUMNS = MEASUREMENT_KEYS

patients = sa.Table(
    "patients",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True),
    sa.Column("pseudonym", sa.String(64), nullable=False, unique=True),
    sa.Column("name", sa.String(200)),  # optional and identifying: never in a de-identified export
    sa.Column("external_ref", sa.String(100)),  # e.g. the clinic's record number; identifying
    sa.Column("birth_date", sa.String(10)),  # ISO date or year
    sa.Column("created_at", sa.DateTime, nullable=False),
)

wounds = sa.Table(
    "wounds",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True),
    sa.Column("patient_id", sa.Integer, sa.ForeignKey("patients.id"), nullable=False, index=True),
    sa.Column("label", sa.String(64), nullable=False),
    sa.Column("body_site", sa.String(200), nullable=False),
    sa.Column("body_site_code", sa.String(40)),  # SNOMED CT body structure code, when known
    # clock convention: "head" = head at 12 o'clock, "heel" = on a foot, heel at 12 and toes at 6
    sa.Column("clock_reference", sa.String(10), nullable=False),
    sa.Column("created_at", sa.DateTime, nullable=False),
    sa.Column("head_direction", sa.JSON),  # added in schema 2: the head-to-toe direction set once per wound
)

operators = sa.Table(
    "operators",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True),
    sa.Column("username", sa.String(80), nullable=False, unique=True),
    sa.Column("display_name", sa.String(200)),
    sa.Column("role", sa.String(20), nullable=False),
    sa.Column("secret_hash", sa.String(300), nullable=False),
    sa.Column("created_at", sa.DateTime, nullable=False),
    sa.Column("disabled", sa.Boolean, nullable=False),
)

visits = sa.Table(
    "visits",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True),
    sa.Column("wound_id", sa.Integer, sa.ForeignKey("wounds.id"), nullable=False),
    sa.Column("visited_at", sa.DateTime, nullable=False),
    sa.Column("operator_id", sa.Integer, sa.ForeignKey("operators.id")),
    sa.Column("note", sa.Text),
    sa.Index("ix_visits_wound_time", "wound_id", "visited_at"),  # schema 2: the history query
    # schema 3: the version history, reopening and every export show; changed only with an audit row
    sa.Column("current_measurement_id", sa.Integer, sa.ForeignKey("measurements.id", use_alter=True)),
)

captures = sa.Table(
    "captures",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True),
    sa.Column("visit_id", sa.Integer, sa.ForeignKey("visits.id"), nullable=False, index=True),
    sa.Column("folder", sa.String(300), nullable=False),  # relative to the file store
    sa.Column("manifest_sha256", sa.String(64), nullable=False, index=True),
    sa.Column("device", sa.JSON),
    sa.Column("source", sa.JSON),
    sa.Column("created_at", sa.DateTime, nullable=False),
)

capture_files = sa.Table(
    "capture_files",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True),
    sa.Column("capture_id", sa.Integer, sa.ForeignKey("captures.id"), nullable=False, index=True),
    sa.Column("role", sa.String(80), nullable=False),
    sa.Column("relpath", sa.String(400), nullable=False, unique=True),
    sa.Column("sha256", sa.String(64), nullable=False),
    sa.Column("size_bytes", sa.BigInteger, nullable=False),
    # schema 3: the version the file belongs to (its measurements.json, mesh, masks); NULL: the whole capture's
    sa.Column("measurement_id", sa.Integer, sa.ForeignKey("measurements.id"), index=True),
)

measurements = sa.Table(
    "measurements",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True),
    sa.Column("visit_id", sa.Integer, sa.ForeignKey("visits.id"), nullable=False),
    sa.Column("capture_id", sa.Integer, sa.ForeignKey("captures.id")),
    sa.Column("version", sa.Integer, nullable=False),
    sa.Column("supersedes_id", sa.Integer, sa.ForeignKey("measurements.id")),
    sa.Column("created_at", sa.DateTime, nullable=False),
    sa.Column("created_by", sa.String(80), nullable=False),
    sa.Column("reason", sa.Text),
    sa.Column("quality_status", sa.String(20), nullable=False),
    sa.Column("quality_reasons", sa.JSON, nullable=False),
    *[sa.Column(c, sa.Float) for c in VALUE_COLUMNS],
    sa.Column("uncertainty", sa.JSON, nullable=False),
    sa.Column("area_sdc_mm2", sa.Float),
    sa.Column("algorithm_version", sa.String(80)),
    sa.Column("model_version", sa.String(200)),
    sa.Column("parameters", sa.JSON, nullable=False),
    sa.Column("capture_sha256", sa.String(64)),
    sa.Column("document", sa.JSON, nullable=False),  # the full measurements.json as saved
    sa.UniqueConstraint("visit_id", "version", name="uq_measurements_visit_version"),
    sa.Index("ix_measurements_visit_version", "visit_id", "version"),  # schema 2
)

observations = sa.Table(  # schema 2
    "observations",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True),
    sa.Column("visit_id", sa.Integer, sa.ForeignKey("visits.id"), nullable=False, index=True),
    sa.Column("created_at", sa.DateTime, nullable=False),
    sa.Column("created_by", sa.String(80), nullable=False),
    sa.Column("undermining", sa.JSON, nullable=False),  # [{"depth_mm", "from_clock", "to_clock"}]
    sa.Column("tunnelling", sa.JSON, nullable=False),  # [{"depth_mm", "clock"}]
    sa.Column("tissue", sa.JSON, nullable=False),  # {"granulation": %, "slough": %, ...}
    sa.Column("exudate_amount", sa.String(20)),
    sa.Column("exudate_type", sa.String(20)),
    sa.Column("note", sa.Text),
)

audit_log = sa.Table(
    "audit_log",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True),
    sa.Column("at", sa.DateTime, nullable=False),
    sa.Column("actor", sa.String(80), nullable=False),
    sa.Column("role", sa.String(20), nullable=False),
    sa.Column("action", sa.String(60), nullable=False),
    # plain integers, no foreign keys: the log outlives a deleted patient and names nobody
    sa.Column("patient_id", sa.Integer),
    sa.Column("wound_id", sa.Integer),
    sa.Column("origin", sa.String(200), nullable=False),
    sa.Column("detail", sa.JSON, nullable=False),
)
