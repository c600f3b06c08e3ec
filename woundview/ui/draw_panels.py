"""The viser layer's per-client controls: each connection's sign-in button and dialog, its Session and History
panels once signed in (identifiers, Save, earlier results, the trend, two visits side by side, exports, viewer
links) (:class:`ClientPanels`, a part of :class:`woundview.ui.app.View`).  What they decide is
:mod:`woundview.ui.session`'s and :mod:`woundview.ui.records_actions`'s; these draw and forward."""

from __future__ import annotations

import html
import logging
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import numpy as np

from .browser_mesh import BROWSER_MAX_FACES, browser_mesh, trimesh_of
from .controller import Reply
from .presentation import field_hint, qr_image, signed_in_label, version_text
from .records import EXPORT_FORMATS
from .scene import R_WORLD_CAMERA

log = logging.getLogger(__name__)


class ClientPanels:
    """Each operator client's own Session and History controls (a part of :class:`~woundview.ui.app.View`)."""

    # -- each signed-in client's own controls ----------------------------------------------------------
    def _build_panel(self, gui: Any, client: Any = None, actor: Any = None) -> SimpleNamespace:
        """The Session and History controls of one signed-in client (``gui`` = its ``client.gui``), placed in
        the shared tabs; with no records store, ``gui`` is the server's and the panel is everyone's."""
        import viser

        p = SimpleNamespace(client=client, gui=gui, sessions={}, visit_keys={}, history_plots=[])
        a, b, c = self.sign_in_order, self.btn_save.order, self.btn_viewer_link.order
        before = iter(a + (b - a) * k / 5 for k in (1, 2, 3, 4))
        after = iter(b + (c - b) * k / 6 for k in (1, 2, 3, 4, 5))
        with self.session_tab:
            p.signed_md = gui.add_markdown(
                f"Signed in: **{html.escape(actor.username)}** ({actor.role})." if actor is not None else "",
                order=next(before),
            )
            p.patient = gui.add_text("Patient identifier", initial_value="", order=next(before))
            p.wound = gui.add_text("Wound identifier", initial_value="", order=next(before))
            # the hint right below the fields, as they are typed (issue 14: "left heel" was refused only at Save)
            p.id_hint = gui.add_markdown("", order=next(before))
            p.saved_md = gui.add_markdown("", order=next(after))
            p.div1 = gui.add_divider(order=next(after))
            p.sessions_dd = gui.add_dropdown("Earlier results", ("—",), initial_value="—", order=next(after))
            p.btn_reopen = gui.add_button("Reopen", icon=viser.Icon.FOLDER_OPEN, order=next(after))
            p.btn_reopen.on_click(self._on_reopen)
            p.div2 = gui.add_divider(order=next(after))
        with self.history_tab:
            p.history_md = gui.add_markdown("Save or reopen a result to see its wound's history.")
            p.history_folder = gui.add_folder("Trend", expand_by_default=True)
            p.versions_folder = gui.add_folder("Versions (old pipeline vs new)", expand_by_default=True, visible=False)
            with p.versions_folder:
                p.versions_md = gui.add_markdown("")
            p.cmp_a = gui.add_dropdown("Compare visit", ("—",), initial_value="—", disabled=True)
            p.cmp_b = gui.add_dropdown("with visit", ("—",), initial_value="—", disabled=True)
            p.btn_cmp = gui.add_button("Show both side by side", icon=viser.Icon.COLUMNS, disabled=True)
            p.btn_cmp.on_click(self._on_compare)
            p.btn_cmp_back = gui.add_button("Back to the result", visible=False)
            p.btn_cmp_back.on_click(self._on_compare_back)
            p.div3 = gui.add_divider()
            p.export_dd = gui.add_dropdown("Export format", tuple(EXPORT_FORMATS), initial_value="report")
            p.deidentify = gui.add_checkbox("De-identified (no identifiers, dates but the year)", False)
            p.btn_export = gui.add_button("Download export", icon=viser.Icon.DOWNLOAD, disabled=True)
            p.btn_export.on_click(self._on_export)

        def hint(_e=None) -> None:
            texts = [
                f"{what}: {h[2:]}"
                for what, f in (("Patient", p.patient), ("Wound", p.wound))
                if str(f.value).strip() and (h := field_hint(str(f.value)))
            ]
            p.id_hint.content = "  \n".join(texts)

        p.patient.on_update(hint)
        p.wound.on_update(hint)
        self._refresh_sessions(p)
        self._refresh_history_of(p)
        return p

    def _panel(self, event) -> SimpleNamespace | None:
        """The event's client's own controls (None for a client that has not signed in)."""
        return self.panels.get(event.client_id, self.panels.get(None))

    def _on_client_new(self, client) -> None:
        """A new operator connection: its own sign-in button (which later says who is signed in on it) and its own
        History note (issue 14: both were shared, and still said "Sign in…" after signing in)."""
        import viser

        with self.session_tab:
            btn = client.gui.add_button("Sign in…", icon=viser.Icon.LOGIN, order=self.sign_in_order)
        btn.on_click(self._on_sign_in)
        with self.history_tab:
            note = client.gui.add_markdown(
                "Sign in (Session tab) to see a wound's history, compare visits and export.",
                order=self.history_note.order + 1e-3,
            )
        self.who[client.client_id] = SimpleNamespace(btn=btn, note=note)

    def _show_signed_in(self, cid: int, actor: Any) -> None:
        w = self.who.get(cid)
        if w is None:
            return
        w.btn.label = signed_in_label(actor.username, actor.role)
        w.note.content = ""
        w.note.visible = False

    def _on_client_gone(self, client) -> None:
        cid = client.client_id
        self.who.pop(cid, None)
        self.sessions.forget(cid)
        self.panels.pop(cid, None)  # its client.gui elements went with it

    # -- who: sign-in and the audit log ------------------------------------------------------------
    def _on_sign_in(self, event, then: Callable[[Any], None] | None = None) -> None:
        """The sign-in dialog; ``then(actor)`` runs once signed in (Save asks for a sign-in first)."""
        client = event.client
        cid = event.client_id
        why = self.sessions.open_dialog(cid)  # one dialog per client (a flood of presses builds nothing)
        if why is not None:
            if why:
                self._say(client, Reply(False, why))
            return
        first = self.sessions.first_account()
        pin: list[str] = []
        #: the first account's PIN as typed the first time (it is typed twice: issue 14, once was unconfirmed)
        first_pin: list[str] = []
        with client.gui.add_modal("Sign in") as modal:
            if first:
                client.gui.add_markdown(
                    "No operator account exists yet: this creates the **first account (admin)** "
                    "with the name and PIN you enter. You type the PIN twice."
                )
            name = client.gui.add_text("Operator name", initial_value="")
            shown = client.gui.add_markdown("PIN: _(tap the digits)_")
            rows = [
                client.gui.add_button_group("PIN" if i == 0 else "", keys)
                for i, keys in enumerate((("1", "2", "3"), ("4", "5", "6"), ("7", "8", "9"), ("⌫", "0", "C")))
            ]
            ok = client.gui.add_button("Sign in", color="teal")
            cancel = client.gui.add_button("Cancel")

            def key(e) -> None:
                k = e.target.value
                if k == "⌫":
                    del pin[-1:]
                elif k == "C":
                    pin.clear()
                elif len(pin) < 12:
                    pin.append(k)
                shown.content = "PIN: " + ("•" * len(pin) if pin else "_(tap the digits)_")

            for r in rows:
                r.on_click(key)

            def check(typed_name: str, typed_pin: str, origin: str) -> None:
                out = self.sessions.check(cid, typed_name, typed_pin, origin, first=first, first_pin=first_pin)
                if out.kind == "step":
                    shown.content = "PIN: _(tap the digits)_ — **" + out.message + "**"
                    ok.label = "Confirm PIN" if out.confirm else "Sign in"
                    return
                if out.kind == "refused":
                    shown.content = f"PIN: _(tap the digits)_ — **{html.escape(out.message)}**"
                    return
                if out.kind == "gone":
                    return
                modal.close()
                self._say(client, Reply(True, out.message))
                self._show_signed_in(cid, out.actor)
                old = self.panels.pop(cid, None)
                if old is not None:
                    self._remove_panel(old)
                self.panels[cid] = self._build_panel(client.gui, client, out.actor)
                if then is not None:
                    then(out.actor)

            @ok.on_click
            def _(_e) -> None:
                typed_pin = "".join(pin)
                pin.clear()
                typed_name, origin = str(name.value), self._origin(cid)

                def job() -> None:
                    check(typed_name, typed_pin, origin)

                if self.sessions.submit(cid, job) == "full":
                    shown.content = "PIN: _(tap the digits)_ — **Busy: try again in a moment.**"

            @cancel.on_click
            def _(_e) -> None:
                modal.close()
                self.sessions.close_dialog(cid)

    def _remove_panel(self, p: SimpleNamespace) -> None:
        handles = [
            h
            for k, h in vars(p).items()
            if k not in ("client", "gui") and hasattr(h, "remove") and not isinstance(h, (dict, list))
        ] + list(p.history_plots)
        for h in handles:
            try:
                h.remove()
            except Exception:
                pass

    # -- sessions -----------------------------------------------------------------------------------
    def _on_save(self, event) -> None:
        """Save (on the Result tab, and the Session tab): sign in first where a store needs it, then a dialog with
        both identifiers, each checked as it is typed, and what will be saved."""
        client = event.client
        g = self.sessions.save_gate(event.client_id)
        if g.next == "refuse":
            self._say(client, Reply(False, g.message))
        elif g.next == "sign_in":
            self._on_sign_in(event, then=lambda actor: self._save_dialog(client, event.client_id))
        else:
            self._save_dialog(client, event.client_id)

    def _save_dialog(self, client: Any, cid: int) -> None:
        p = self.panels.get(cid, self.panels.get(None))
        actor = self.sessions.actor_of(cid)
        cur = self.c.result
        if client is None or cur is None or p is None:
            return
        with client.gui.add_modal("Save the result") as modal:
            client.gui.add_markdown(
                f"Saves **{len(self.c.versions)} version(s)**; the one shown (**{cur.number} — "
                f"{html.escape(cur.label)}**) becomes the visit's current one."
            )
            patient = client.gui.add_text("Patient identifier", initial_value=str(p.patient.value))
            patient_hint = client.gui.add_markdown("")
            wound = client.gui.add_text("Wound identifier", initial_value=str(p.wound.value))
            wound_hint = client.gui.add_markdown("")
            yes = client.gui.add_button("Yes, save", color="teal")
            no = client.gui.add_button("Cancel")

            def validate(_e=None) -> bool:
                bad = False
                for field_h, hint_h in ((patient, patient_hint), (wound, wound_hint)):
                    hint_h.content = field_hint(str(field_h.value))
                    bad = bad or bool(hint_h.content)
                yes.disabled = bad
                return not bad

            patient.on_update(validate)
            wound.on_update(validate)
            validate()

            @yes.on_click
            def _(_e) -> None:
                if not validate():
                    return
                try:
                    pid = self.c.check_identifier("patient identifier", str(patient.value))
                    wid = self.c.check_identifier("wound identifier", str(wound.value))
                except Exception as exc:
                    wound_hint.content = f"⚠ {html.escape(str(exc))}"
                    return
                modal.close()
                p.patient.value, p.wound.value = pid, wid
                reply = self.c.save(pid, wid, actor=actor)
                self._say(client, reply)
                if reply.ok:
                    saved = f"Saved: `{self.c.saved_dir}`"
                    p.saved_md.content = saved
                    self.version_md.content = version_text(self.c)
                    self.refresh_history()

            @no.on_click
            def _(_e) -> None:
                modal.close()

    def _refresh_sessions(self, p: SimpleNamespace) -> None:
        rows = self.c.saved_sessions()
        p.sessions = {r["label"]: r["key"] for r in rows}
        opts = tuple(p.sessions) or ("—",)
        p.sessions_dd.options = opts
        p.sessions_dd.value = opts[0]

    def _on_reopen(self, event) -> None:
        p = self._panel(event)
        if p is None:
            return
        reply = self.actions.reopen(event.client_id, p.sessions.get(p.sessions_dd.value))
        self._say(event.client, reply)
        if reply.ok:
            self.refresh_history()

    # -- history, side by side, exports -------------------------------------------------------------
    def refresh_history(self) -> None:
        """The trend of the shown result's wound on every signed-in client's History tab."""
        for p in list(self.panels.values()):
            try:
                self._refresh_history_of(p)
            except Exception:
                log.debug("history refresh failed", exc_info=True)

    def _refresh_history_of(self, p: SimpleNamespace) -> None:
        """Plots, PAR, the 4- and 8-week rules and the visits to compare, on one panel."""
        import viser.uplot as up  # noqa: F401 — the plots need it installed

        for h in p.history_plots:
            h.remove()
        p.history_plots = []
        panel = self.actions.history_panel()
        for h in (p.cmp_a, p.cmp_b, p.btn_cmp, p.btn_export):
            h.disabled = not panel.enabled
        p.history_md.content = panel.text
        if not panel.enabled:
            p.versions_folder.visible = False
            return
        if not panel.complete:
            return
        p.versions_md.content = panel.versions_md
        p.versions_folder.visible = bool(panel.versions_md)
        t = panel.trend
        if t is not None:
            days, area, depth, vol = t.days, t.area_cm2, t.max_depth_mm, t.volume_cm3
            pts_style = {"show": True, "size": 9}
            with p.history_folder:
                p.history_plots.append(
                    p.gui.add_uplot(
                        (days, area),
                        (
                            {"label": "day"},
                            {"label": "area (cm²)", "stroke": "#c8463c", "width": 2, "points": pts_style},
                        ),
                        title="Area over visits (cm²)",
                        aspect=1.6,
                        scales={"x": {"time": False}},
                    )
                )
                p.history_plots.append(
                    p.gui.add_uplot(
                        (days, depth, vol),
                        (
                            {"label": "day"},
                            {"label": "max depth (mm)", "stroke": "#0b6e8a", "width": 2, "points": pts_style},
                            {"label": "volume (cm³)", "stroke": "#50a050", "width": 2, "points": pts_style},
                        ),
                        title="Depth (mm) and volume (cm³)",
                        aspect=1.6,
                        scales={"x": {"time": False}},
                    )
                )
        p.visit_keys = dict(panel.visits)
        opts = tuple(panel.visits) or ("—",)
        p.cmp_a.options = opts
        p.cmp_b.options = opts
        p.cmp_a.value = opts[0]
        p.cmp_b.value = opts[-1]
        p.btn_cmp.disabled = len(panel.visits) < 2

    def _on_compare(self, event) -> None:
        """Two visits' meshes side by side (the earlier on the left), each in its own reference frame, drawn for
        the client that asked only (earlier visits are not the current result)."""
        p = self._panel(event)
        if p is None:
            return
        pair = self.actions.compare(event.client_id, p.visit_keys.get(p.cmp_a.value), p.visit_keys.get(p.cmp_b.value))
        if isinstance(pair, Reply):
            self._say(event.client, pair)
            return
        self._clear_extra()
        for n in self._result_nodes:
            n.visible = False
        scene = event.client.scene if event.client is not None else self.server.scene
        centres = [
            np.median(b.vertices_m if b is not None else rv.mesh.vertices_m, axis=0)
            for rv, b in zip(pair.views, pair.beds)
        ]
        gap = 0.09
        for i, (rv, c, label) in enumerate(zip(pair.views, centres, (p.cmp_a.value, p.cmp_b.value))):
            shift = np.array([(i - 0.5) * gap, 0.0, 0.0]) - c * np.array([1.0, 1.0, 0.0])
            verts, faces, colors = browser_mesh(rv, BROWSER_MAX_FACES // 2)
            tm = trimesh_of(verts + shift.astype(np.float32), faces, colors)
            self._extra_nodes.append(scene.add_mesh_trimesh(f"/world/compare/m{i}", tm))
            top = np.array([(i - 0.5) * gap, -0.045, c[2]])
            self._extra_nodes.append(
                scene.add_label(f"/world/compare/l{i}", f"Visit {label}", position=tuple(top.tolist()))
            )
        z = float(np.mean([c[2] for c in centres]))
        look = tuple((R_WORLD_CAMERA @ np.array([0.0, 0.0, z])).tolist())
        pos = tuple((R_WORLD_CAMERA @ np.array([0.0, 0.0, z - 0.22])).tolist())
        if event.client is not None:
            event.client.camera.position = pos
            event.client.camera.look_at = look
        p.btn_cmp_back.visible = True
        self.sessions.audit(event.client_id, "compare_visits", visits=list(pair.visits))

    def _on_export(self, event) -> None:
        p = self._panel(event)
        if p is None:
            return
        out = self.actions.export(event.client_id, str(p.export_dd.value), bool(p.deidentify.value))
        if out is None:
            return
        if isinstance(out, Reply):
            self._say(event.client, out)
            return
        event.client.send_file_download(out.name, out.content, save_immediately=True)
        self._say(event.client, out.reply)

    def _on_viewer_link(self, event) -> None:
        link = self.actions.viewer_link(event.client_id, self.viewer_gate)
        if isinstance(link, Reply):
            self._say(event.client, link)
            return
        client = event.client
        minutes = self.viewer_gate.config.link_ttl_s / 60
        with client.gui.add_modal("Viewer link") as modal:
            client.gui.add_markdown(f"Single use, valid {minutes:.0f} min. Share it only with the specialist.")
            client.gui.add_html(f"<p class='woundview-link' data-testid='viewer-link'>{html.escape(link)}</p>")
            client.gui.add_image(qr_image(link), label="Scan with the viewer's device", format="png")
            close = client.gui.add_button("Close")

            @close.on_click
            def _(_e) -> None:
                modal.close()

    def _on_revoke(self, event) -> None:
        if self.on_revoke_viewers is None:
            return
        self._say(event.client, self.actions.revoke_viewers(event.client_id, self.on_revoke_viewers))
