"""Two visits side by side on a real viser server (the stand-in pipeline stores no meshes, so the records store's
mesh reader is stood in for): drawn beside each other in place of the result, audited, and back to the result."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from _ui_standins import (
    plane_mesh,
    standin_controller,
    synthetic_frame,
)

from woundview.types import Mesh
from woundview.ui.records import AppRecords


def test_two_visits_side_by_side_replace_the_result_until_back(tmp_path, monkeypatch):
    viser = pytest.importorskip("viser")
    from woundview.ui.app import View

    records = AppRecords.open(tmp_path / "data")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        c = standin_controller(tmp_path / "data", records)
        v = View(server, c, operator=True, about_html="")
        assert c.start_capture("tablet").ok
        for i in list(range(12)) + [0]:
            c.on_frame(synthetic_frame(i))
        assert c.stage == "result", c.message
        actor, _ = records.sign_in("nurse1", "2468", "10.0.0.1")
        v.sessions.actors[1] = actor
        p = v.panels[1] = v._build_panel(server.gui, None, actor)
        p.visit_keys = {"1: day 0": 11, "2: day 7": 12}
        for dd, value in ((p.cmp_a, "1: day 0"), (p.cmp_b, "2: day 7")):
            dd.options = tuple(p.visit_keys)
            dd.value = value
        surface = plane_mesh()
        bed = Mesh(surface.vertices_m, surface.faces[: surface.n_faces // 2], None, surface.frame)
        monkeypatch.setattr(records, "visit_mesh", lambda visit: (surface, bed if visit == 11 else None))
        ev = SimpleNamespace(client=None, client_id=1)

        v._on_compare(ev)
        assert sorted(n.name for n in v._extra_nodes) == [
            "/world/compare/l0",
            "/world/compare/l1",
            "/world/compare/m0",
            "/world/compare/m1",
        ]
        assert not any(n.visible for n in v._result_nodes) and p.btn_cmp_back.visible
        (row,) = [r for r in records.store.audit_entries() if r["action"] == "compare_visits"]
        assert row["actor"] == "nurse1" and row["detail"] == {"visits": [11, 12]}

        v._on_compare_back(ev)
        assert v._extra_nodes == [] and not p.btn_cmp_back.visible
        assert all(n.visible for n in v._result_nodes)  # the result is shown again
    finally:
        server.stop()
        records.close()
