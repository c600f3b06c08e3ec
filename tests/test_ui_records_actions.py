"""What the Session and History tabs do with the records store (woundview.ui.records_actions), without viser:
the history panel, two visits side by side, exports, reopening, viewer links and ending viewer access — each
refused before a sign-in (or for an account that only looks), each audited as the client's operator."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from _ui_standins import (
    plane_mesh,
    standin_controller,
    synthetic_frame,
)

from woundview.types import Mesh
from woundview.ui.controller import AppController, Reply
from woundview.ui.records import AppRecords
from woundview.ui.records_actions import NO_HISTORY_TEXT, ExportFile, RecordsActions, VisitPair
from woundview.ui.session import ClientSessions

CID = 4  # the browser connection pressing the buttons


@pytest.fixture
def app(tmp_path):
    records = AppRecords.open(tmp_path / "data")
    c = standin_controller(tmp_path / "data", records)
    sessions = ClientSessions(c, origin=lambda cid: f"10.0.0.{cid}")
    yield SimpleNamespace(c=c, records=records, sessions=sessions, actions=RecordsActions(c, sessions))
    records.close()


def sweep(c: AppController) -> None:
    assert c.start_capture("tablet").ok
    for i in list(range(12)) + [0]:
        c.on_frame(synthetic_frame(i))
    assert c.stage == "result", c.message


def sign_in(app, name: str = "nurse1", role: str | None = None):
    """``name`` signed in on :data:`CID` (the first account is an admin; ``role`` makes a further one)."""
    admin, _ = app.records.sign_in("nurse1", "2468", "10.0.0.1")
    if role is None:
        app.sessions.actors[CID] = admin
        return admin
    app.records.add_operator(name, "1357", role, admin)
    actor, _ = app.records.sign_in(name, "1357", f"10.0.0.{CID}")
    app.sessions.actors[CID] = actor
    return actor


def audit(app, action: str) -> list[dict]:
    return [r for r in app.records.store.audit_entries() if r["action"] == action]


def two_visits(app) -> list[int]:
    actor = sign_in(app)
    visits = []
    for _ in range(2):
        sweep(app.c)
        assert app.c.save("P-001", "heel", actor=actor).ok
        visits.append(app.c.saved_visit)
    return visits


def test_the_history_panel_follows_the_shown_wound(app):
    none = app.actions.history_panel()
    assert not none.enabled and none.text == NO_HISTORY_TEXT and none.visits == {} and none.trend is None
    visits = two_visits(app)
    p = app.actions.history_panel()
    assert p.enabled and p.complete
    assert p.text.startswith("**Wound heel of patient P-001** — 2 usable visit(s).")
    assert list(p.visits.values()) == visits  # oldest first, labelled by their number and area
    assert all(label.startswith(f"{i + 1}: day 0 — ") and label.endswith(" cm²") for i, label in enumerate(p.visits))
    assert p.trend is not None and len(p.trend.days) == 2 and (p.trend.area_cm2 > 0).all()
    assert p.versions_md == ""  # one version per visit: nothing to set side by side


def test_two_visits_side_by_side(app, monkeypatch):
    a, b = two_visits(app)
    app.sessions.actors.clear()
    refused = app.actions.compare(CID, a, b)
    assert refused == Reply(False, "Sign in (Session tab) to see a wound's history.")
    sign_in(app, "dr", "viewer")  # looking at the history is a viewer account's right
    assert app.actions.compare(CID, a, a) == Reply(False, "Pick two different visits.")
    assert app.actions.compare(CID, a, None) == Reply(False, "Pick two different visits.")
    # the stand-in pipeline stores no meshes: the store's own refusal is said
    assert app.actions.compare(CID, a, b) == Reply(False, f"Cannot show the visits: visit {a}: no mesh.ply stored")
    surface = plane_mesh()
    half = Mesh(surface.vertices_m, surface.faces[: surface.n_faces // 2], None, surface.frame)  # the wound bed
    monkeypatch.setattr(app.records, "visit_mesh", lambda v: (surface, half if v == a else None))
    pair = app.actions.compare(CID, b, a)
    assert isinstance(pair, VisitPair) and pair.visits == (b, a) and pair.beds == [None, half]
    assert pair.views[0].mesh is surface and pair.views[0].face_labels is None  # no bed saved: nothing tinted
    labels = pair.views[1].face_labels
    assert labels.sum() == surface.n_faces // 2 and labels[: surface.n_faces // 2].all()  # its bed's faces


def test_exports_need_a_writing_account_and_a_saved_wound(app):
    assert app.actions.export(CID, "csv", False) == Reply(False, "Sign in (Session tab) to export.")
    sign_in(app, "dr", "viewer")
    assert app.actions.export(CID, "csv", False) == Reply(False, "The account dr (viewer) may not export.")
    sign_in(app)
    assert app.actions.export(CID, "csv", False) == Reply(False, "Save or reopen a result first.")
    sweep(app.c)
    assert app.c.save("P-001", "heel", actor=app.sessions.actor_of(CID)).ok
    out = app.actions.export(CID, "csv", False)
    assert isinstance(out, ExportFile) and out.name == "P-001_heel_csv.csv" and b"area" in out.content
    assert (
        out.reply.ok
        and out.reply.message == f"P-001_heel_csv.csv ({len(out.content) / 1024:.0f} kB) sent to this device."
    )
    anon = app.actions.export(CID, "json", True)
    assert anon.name.startswith("deidentified_") and b"P-001" not in anon.content
    bad = app.actions.export(CID, "docx", False)
    assert not bad.ok and bad.message.startswith("Export failed: export format 'docx'")
    assert [r["actor"] for r in audit(app, "export")] == ["nurse1", "nurse1"]


def test_exports_without_a_records_store_do_nothing(tmp_path):
    c = SimpleNamespace(records=None, wound_id=None)
    actions = RecordsActions(c, ClientSessions(c, origin=str))
    assert actions.export(CID, "csv", False) is None  # nothing to export, nothing to say


def test_reopening_is_refused_before_a_sign_in_and_audited(app):
    (visit, _) = two_visits(app)
    app.sessions.actors.clear()
    assert app.actions.reopen(CID, None) == Reply(False, "No saved result to reopen.")
    assert app.actions.reopen(CID, visit) == Reply(False, "Sign in (Session tab) to reopen results.")
    sign_in(app)
    reply = app.actions.reopen(CID, visit)
    assert reply.ok, reply.message
    assert app.c.saved_visit == visit
    (row,) = audit(app, "reopen_visit")
    assert row["actor"] == "nurse1" and row["detail"] == {"visit_id": visit}


def test_viewer_links_and_ending_viewer_access(app):
    class Gate:
        def issue_link(self) -> str:
            return "https://host:8081/?t=abc"

    assert app.actions.viewer_link(CID, Gate()) == Reply(False, "Sign in (Session tab) to issue viewer links.")
    sign_in(app, "dr", "viewer")
    assert app.actions.viewer_link(CID, Gate()) == Reply(False, "The account dr (viewer) may not issue viewer links.")
    ended = []
    reply = app.actions.revoke_viewers(CID, lambda: ended.append(True))  # a viewer account may end access
    assert reply == Reply(True, "Every viewer session and pending viewer link has ended.") and ended == [True]
    assert [r["actor"] for r in audit(app, "revoke_viewers")] == ["dr"]
    sign_in(app)
    assert app.actions.viewer_link(CID, None) == Reply(False, "No viewer server is running.")
    assert app.actions.viewer_link(CID, Gate()) == "https://host:8081/?t=abc"
    assert [r["actor"] for r in audit(app, "issue_viewer_link")] == ["nurse1"]
