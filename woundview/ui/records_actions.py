"""What the Session and History tabs do with the records store, decided without viser: a wound's history and
trend, two visits side by side, exports, reopening a saved result, viewer links and ending viewer access.

Each action checks the client's sign-in (:class:`~woundview.ui.session.ClientSessions`), reads the store through
:class:`~woundview.ui.records.AppRecords`, writes its audit row and answers with a :class:`Reply` (or what is to
be drawn); :mod:`woundview.ui.app` draws the answer."""

from __future__ import annotations

import html
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .controller import AppController, Reply, ResultView
from .pipeline import bed_face_mask
from .presentation import history_markdown, versions_markdown
from .session import ClientSessions

log = logging.getLogger(__name__)

NO_HISTORY_TEXT = "Save or reopen a result to see its wound's history."


@dataclass
class Trend:
    """The usable visits' numbers over time, for the History tab's two plots (NaN where a visit has none)."""

    days: np.ndarray
    area_cm2: np.ndarray
    max_depth_mm: np.ndarray
    volume_cm3: np.ndarray


@dataclass
class HistoryPanel:
    """What one client's History tab shows of the shown result's wound.

    ``enabled``: there is a wound to show (compare and export usable).  ``complete`` False: its history could
    not be read (``text`` says why) and the rest of the tab stays as it was."""

    enabled: bool
    text: str
    complete: bool = True
    versions_md: str = ""
    trend: Trend | None = None
    #: the visits to compare, label → visit id (oldest first)
    visits: dict[str, int] = field(default_factory=dict)


@dataclass
class VisitPair:
    """Two visits to show side by side, in the order asked: each one's surface drawn with its wound bed tinted
    (``views``), and the wound bed (None where none was saved) the pair is centred on."""

    visits: tuple[int, int]
    views: list[ResultView]
    beds: list[Any]


@dataclass
class ExportFile:
    name: str
    content: bytes
    reply: Reply


class RecordsActions:
    """The records store's side of one server's screens (see the module's docstring)."""

    def __init__(self, controller: AppController, sessions: ClientSessions) -> None:
        self.c = controller
        self.sessions = sessions

    # -- history ------------------------------------------------------------------------------------
    def history_panel(self) -> HistoryPanel:
        """The shown result's wound: PAR and the 4- and 8-week rules, its versions side by side, the trend and the
        visits to compare (nothing without a records store or before a result is saved or reopened)."""
        r, wid = self.c.records, self.c.wound_id
        if r is None or wid is None:
            return HistoryPanel(False, NO_HISTORY_TEXT)
        try:
            hist = r.history(wid)
        except Exception as exc:
            return HistoryPanel(True, f"History not available: {html.escape(str(exc))}", complete=False)
        try:
            vmd = versions_markdown(r.version_rows(wid))
        except Exception:
            log.exception("versions of wound %s", wid)
            vmd = ""
        pts = [pt for pt in hist.points if pt.usable and pt.days is not None]
        trend = None
        if pts:
            trend = Trend(
                np.array([pt.days for pt in pts], float),
                np.array([pt.area_mm2 / 100.0 for pt in pts], float),
                np.array([np.nan if pt.max_depth_mm is None else pt.max_depth_mm for pt in pts], float),
                np.array([np.nan if pt.volume_mm3 is None else pt.volume_mm3 / 1000.0 for pt in pts], float),
            )
        visits = {f"{i + 1}: day {pt.days:.0f} — {pt.area_mm2 / 100:.2f} cm²": pt.visit_id for i, pt in enumerate(pts)}
        return HistoryPanel(True, history_markdown(hist, *self.c.session_ids), True, vmd, trend, visits)

    def compare(self, cid: int, a: int | None, b: int | None) -> Reply | VisitPair:
        """Visits ``a`` and ``b`` side by side: their surfaces with the wound bed tinted, or a refusal (not signed
        in; not two different visits; a mesh missing or damaged)."""
        g = self.sessions.gate(cid, "see a wound's history", write=False)
        if g.next == "refuse":
            return Reply(False, g.message)
        if a is None or b is None or a == b:
            return Reply(False, "Pick two different visits.")
        try:
            loaded = [self.c.records.visit_mesh(v) for v in (a, b)]
        except Exception as exc:
            return Reply(False, f"Cannot show the visits: {exc}")
        views = [
            ResultView(None, mesh, bed_face_mask(mesh, bed), [], None, None, [], None)  # type: ignore[arg-type]
            for mesh, bed in loaded
        ]
        return VisitPair((a, b), views, [bed for _, bed in loaded])

    # -- exports ------------------------------------------------------------------------------------
    def export(self, cid: int, fmt: str, deidentify: bool) -> Reply | ExportFile | None:
        """The shown wound in ``fmt`` (the PDF: the chart of the visit shown, its current version; the others:
        the wound), as the client's operator; refused before a sign-in, for an account that only looks, and
        before a result is saved or reopened.  None: no records store, nothing to export (nor to say)."""
        g = self.sessions.gate(cid, "export")
        if g.next == "refuse":
            return Reply(False, g.message)
        if g.actor is None:  # no records store (its button is never enabled)
            return None
        if self.c.wound_id is None:
            return Reply(False, "Save or reopen a result first.")
        try:
            name, content = self.c.records.export(
                self.c.wound_id,
                fmt,
                g.actor,
                deidentify=deidentify,
                visit_id=self.c.saved_visit if fmt == "pdf" else None,
            )
        except Exception as exc:
            return Reply(False, f"Export failed: {exc}")
        return ExportFile(name, content, Reply(True, f"{name} ({len(content) / 1024:.0f} kB) sent to this device."))

    # -- sessions -----------------------------------------------------------------------------------
    def reopen(self, cid: int, key: Any) -> Reply:
        """Reopen the saved result ``key`` (a visit id, or a session folder without a store) as the client's
        operator, audited."""
        if key is None:
            return Reply(False, "No saved result to reopen.")
        if self.c.records is not None:
            g = self.sessions.gate(cid, "reopen results")
            if g.next == "refuse":
                return Reply(False, g.message)
        reply = self.c.reopen_saved(key)
        if reply.ok:
            self.sessions.audit(cid, "reopen_visit", visit_id=key if isinstance(key, int) else None)
        return reply

    # -- viewers ------------------------------------------------------------------------------------
    def viewer_link(self, cid: int, gate: Any) -> Reply | str:
        """A new single-use viewer link from the viewer's access ``gate`` (audited), or a refusal."""
        if self.c.records is not None:
            g = self.sessions.gate(cid, "issue viewer links")
            if g.next == "refuse":
                return Reply(False, g.message)
        if gate is None:
            return Reply(False, "No viewer server is running.")
        link = gate.issue_link()
        self.sessions.audit(cid, "issue_viewer_link")
        return link

    def revoke_viewers(self, cid: int, revoke: Callable[[], None]) -> Reply:
        """End every viewer session and pending link (audited); an account that only looks may do it too."""
        if self.c.records is not None:
            g = self.sessions.gate(cid, "end viewer access", write=False)
            if g.next == "refuse":
                return Reply(False, g.message)
        revoke()
        self.sessions.audit(cid, "revoke_viewers")
        return Reply(True, "Every viewer session and pending viewer link has ended.")
