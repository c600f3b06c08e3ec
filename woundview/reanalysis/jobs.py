"""Which stored versions a re-analysis runs again, and what each run needs (read by the client from the store).

A *source version* is a version measured from the sweep: it has files of its own (its measurements.json, masks,
mesh) and a stored sweep (``capture/…`` files).  Not sources: a version made by a re-analysis (it is re-analysed
through its own source), a correction of numbers made in the store (no files of its own: its source is re-analysed),
and a version whose sweep was never stored (an imported session without its capture folder) — each listed with why.

How a source version is run again:

* measured with the model's masks (``masks.source`` "model"): the re-analysis's pipeline and model make them
  again;
* measured with the capture's own ``masks/`` (stored with the sweep): those again, with the new pipeline (the
  model is not run; the reason says so);
* measured with masks given to it — an operator's correction in the app (its edited masks), or ``--masks``: the
  masks it was measured with (its stored ``masks/``), on the keyframes they cover (the source's reference first)
  when they do not cover every frame;
* with the source's head direction, registration, mesher and filters unless the command sets them
  (:data:`woundview.pipeline.options.INHERITED`); everything else from the command.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import date, datetime
from typing import Any

import sqlalchemy as sa

from ..errors import InputError
from ..pipeline.options import INHERITED, MeasureOptions
from ..records import models as m
from ..records.store import Store, StoreError, version_label

KIND_MODEL = "model masks"
KIND_EDITED = "edited masks"
KIND_GIVEN = "given masks"
KIND_CAPTURE = "capture's own masks"


@dataclass(frozen=True)
class Selection:
    """Which captures: one of wound (row id), patient (pseudonym), since (visits on or after), all."""

    wound_id: int | None = None
    patient: str | None = None
    since: date | None = None
    all: bool = False

    def describe(self) -> str:
        if self.wound_id is not None:
            return f"wound {self.wound_id}"
        if self.patient is not None:
            return f"patient {self.patient}"
        if self.since is not None:
            return f"visits since {self.since.isoformat()}"
        return "the whole store"


@dataclass(frozen=True)
class Job:
    """One source version to run again: everything a worker needs, and nothing of the store's."""

    key: str  # "m<source measurement id>"
    measurement_id: int
    version: int
    visit_id: int
    wound_id: int
    capture_id: int
    kind: str  # KIND_MODEL | KIND_EDITED | KIND_GIVEN
    label: str  # the source version's label
    capture_files: dict[str, tuple[str, str]]  # role "capture/…" → (path in the file store, SHA-256)
    mask_files: dict[str, tuple[str, str]]  # role "masks/<frame>.png" → (path, SHA-256); given masks only
    options: dict[str, Any]  # the effective MeasureOptions (to_json)
    reference_frame: int | None = None  # the source's reference keyframe (pinning given masks)
    expect: dict[str, Any] = field(default_factory=dict)  # what the worker must compute with: the model file's
    #   SHA-256, the libraries' versions, woundview's source SHA-256 (the fingerprint's parts); else it refuses


@dataclass
class Plan:
    todo: list[Job] = field(default_factory=list)
    done: list[tuple[int, int]] = field(default_factory=list)  # (source id, its re-analysis id) already stored
    not_sources: list[tuple[int, str]] = field(default_factory=list)  # (measurement id, why it is not run)
    selected_captures: int = 0


def reanalysis_of(params: Any) -> dict | None:
    r = params.get("reanalysis") if isinstance(params, dict) else None
    return r if isinstance(r, dict) else None


def reanalyses_under(rows, fingerprint_id: str) -> dict[int, int]:
    """source measurement id → the id of its re-analysis under ``fingerprint_id``, among ``rows`` (id, parameters)."""
    out = {}
    for r in rows:
        ra = reanalysis_of(r.parameters)
        if ra is not None and ra.get("fingerprint") == fingerprint_id and ra.get("of_measurement_id") is not None:
            out[int(ra["of_measurement_id"])] = int(r.id)
    return out


def _visit_ids(conn, sel: Selection) -> list[int]:
    q = sa.select(m.visits.c.id).join(m.wounds, m.wounds.c.id == m.visits.c.wound_id)
    if sel.wound_id is not None:
        if conn.execute(sa.select(m.wounds.c.id).where(m.wounds.c.id == sel.wound_id)).first() is None:
            raise StoreError(f"--wound {sel.wound_id}: no such wound in the store")
        q = q.where(m.visits.c.wound_id == sel.wound_id)
    elif sel.patient is not None:
        pid = conn.execute(sa.select(m.patients.c.id).where(m.patients.c.pseudonym == sel.patient)).scalar()
        if pid is None:
            raise StoreError(f"--patient {sel.patient!r}: no such patient in the store")
        q = q.where(m.wounds.c.patient_id == pid)
    elif sel.since is not None:
        start = datetime(sel.since.year, sel.since.month, sel.since.day)  # visited_at is naive UTC
        q = q.where(m.visits.c.visited_at >= start)
    elif not sel.all:
        raise InputError("choose the captures: --wound ID, --patient ID, --since DATE or --all")
    return [int(r[0]) for r in conn.execute(q.order_by(m.visits.c.visited_at, m.visits.c.id))]


def _effective_options(base: MeasureOptions, inherit: set[str], params: dict, doc: dict) -> MeasureOptions:
    stored = params.get("options") if isinstance(params.get("options"), dict) else None
    src = {}
    if stored is not None:
        src = {k: stored.get(k) for k in INHERITED if stored.get(k) is not None}
    else:  # measured before options were kept (the app, an import): what its files say
        recon = params.get("reconstruction") if isinstance(params.get("reconstruction"), dict) else {}
        for k in ("registration", "mesher"):
            if recon.get(k):
                src[k] = recon[k]
        head = doc.get("head_direction") if isinstance(doc.get("head_direction"), dict) else {}
        if head.get("spec"):
            src["head_direction"] = head["spec"]
    return base.with_(**{k: v for k, v in src.items() if k in inherit})


def plan_reanalysis(
    store: Store,
    selection: Selection,
    options: MeasureOptions,
    fingerprint_id: str,
    *,
    inherit: set[str] | frozenset[str] = frozenset(INHERITED),
    expect: dict[str, Any] | None = None,
) -> Plan:
    """The jobs of ``selection`` still to run under ``fingerprint_id`` (and those already run)."""
    plan = Plan()
    cf = m.capture_files.c
    with store.engine.connect() as conn:
        visits = _visit_ids(conn, selection)
        if not visits:
            return plan
        rows = []
        for i in range(0, len(visits), 500):  # bounded IN lists
            chunk = visits[i : i + 500]
            rows += conn.execute(
                sa.select(
                    m.measurements.c.id,
                    m.measurements.c.visit_id,
                    m.measurements.c.capture_id,
                    m.measurements.c.version,
                    m.measurements.c.reason,
                    m.measurements.c.parameters,
                    m.measurements.c.document,
                    m.visits.c.wound_id,
                )
                .join(m.visits, m.visits.c.id == m.measurements.c.visit_id)
                .where(m.measurements.c.visit_id.in_(chunk))
                .order_by(m.measurements.c.visit_id, m.measurements.c.version)
            ).all()
        captures = sorted({int(r.capture_id) for r in rows if r.capture_id is not None})
        files: dict[int, list] = {}
        for i in range(0, len(captures), 500):
            for f in conn.execute(
                sa.select(cf.capture_id, cf.role, cf.relpath, cf.sha256, cf.measurement_id).where(
                    cf.capture_id.in_(captures[i : i + 500])
                )
            ):
                files.setdefault(int(f.capture_id), []).append(f)
        conn.rollback()
    plan.selected_captures = len(captures)
    done = reanalyses_under(rows, fingerprint_id)
    first_of_capture: dict[int, int] = {}
    sweep_of_visit: dict[int, int] = {}
    for r in rows:
        if r.capture_id is not None:
            c = int(r.capture_id)
            first_of_capture[c] = min(first_of_capture.get(c, int(r.id)), int(r.id))
            if any(f.measurement_id is None and f.role.startswith("capture/") for f in files.get(c, [])):
                sweep_of_visit.setdefault(int(r.visit_id), c)
    for r in rows:
        mid = int(r.id)
        params = r.parameters if isinstance(r.parameters, dict) else {}
        doc = r.document if isinstance(r.document, dict) else {}
        if reanalysis_of(params) is not None:
            continue  # a re-analysis: not a source (and not a "not source" either)
        if r.capture_id is None:
            plan.not_sources.append((mid, "no capture stored with this version"))
            continue
        fl = files.get(int(r.capture_id), [])
        own = [f for f in fl if f.measurement_id is not None and int(f.measurement_id) == mid]
        if not own and first_of_capture.get(int(r.capture_id)) == mid:
            # stored before schema 3 named each file's version: the capture's files are its first version's
            own = [f for f in fl if f.measurement_id is None and not f.role.startswith("capture/")]
        # the sweep: this capture's, else the visit's (an imported session stored its later versions in captures
        # of their own, the raw frames only with the first)
        sweep_capture = int(r.capture_id)
        sweep = {
            f.role: (f.relpath, f.sha256) for f in fl if f.measurement_id is None and f.role.startswith("capture/")
        }
        if not sweep and int(r.visit_id) in sweep_of_visit:
            sweep_capture = sweep_of_visit[int(r.visit_id)]
            sweep = {
                f.role: (f.relpath, f.sha256)
                for f in files.get(sweep_capture, [])
                if f.measurement_id is None and f.role.startswith("capture/")
            }
        if not own:
            plan.not_sources.append(
                (mid, "a correction of numbers made in the store (its source version is re-analysed)")
            )
            continue
        if not sweep:
            plan.not_sources.append((mid, "the sweep was not stored with this visit (nothing to measure again)"))
            continue
        if mid in done:
            plan.done.append((mid, done[mid]))
            continue
        label = version_label(r.reason)
        source = (doc.get("masks") or {}).get("source") if isinstance(doc.get("masks"), dict) else None
        given = source == "given"
        kind = KIND_CAPTURE if source == "capture" else KIND_MODEL
        masks = {}
        if given:
            kind = KIND_GIVEN if label == "automatic" else KIND_EDITED
            masks = {f.role: (f.relpath, f.sha256) for f in own if f.role.startswith("masks/")}
        opts = _effective_options(options, set(inherit), params, doc)
        ref = doc.get("reference_frame")
        plan.todo.append(
            Job(
                f"m{mid}",
                mid,
                int(r.version),
                int(r.visit_id),
                int(r.wound_id),
                sweep_capture,
                kind,
                label,
                sweep,
                masks,
                opts.to_json(),
                int(ref) if isinstance(ref, int) else None,
                dict(expect or {}),
            )
        )
    return plan


def parse_since(value: str | None) -> date | None:
    if value is None:
        return None
    try:
        return date.fromisoformat(value)
    except ValueError:
        raise InputError(f"--since {value!r}: expected YYYY-MM-DD") from None
