"""Wound records over time: a durable store of patients, wounds, visits, captures and measurements.

The small API the app and the CLI call::

    from woundview.records import open_store, Actor
    store = open_store(data_dir, database_url=None, actor=Actor("nurse1", "operator", "10.0.0.5"))
    pid = store.create_patient()                      # a random pseudonym
    wid = store.add_wound(pid, "left heel", clock_reference="heel")
    saved = store.save_measurement(wid, "out/measure")  # a `woundview measure` output folder
    hist = store.wound_history(wid)                   # area/depth/volume over visits, PAR, rule flags
    export_from_store(store, f"wound:{wid}", "fhir", "wound.json")  # woundview.export: audited

See ``docs/records.md`` for the data folder, the session-folder import and the schema.
"""

from .history import HistoryPoint, RuleResult, WoundHistory, compute_history
from .importer import SESSION_SCHEMA, import_session, import_sessions
from .store import Actor, ReconcileReport, Saved, Store, StoreError, default_data_dir, open_store

__all__ = [
    "open_store",
    "Store",
    "StoreError",
    "Actor",
    "Saved",
    "ReconcileReport",
    "default_data_dir",
    "WoundHistory",
    "HistoryPoint",
    "RuleResult",
    "compute_history",
    "import_session",
    "import_sessions",
    "SESSION_SCHEMA",
]
