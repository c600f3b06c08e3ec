"""The viser layer: draws the controller's state on the operator and viewer servers, forwards presses and taps.

Two servers, two roles (derived from which port was reached, since a viser
``ClientHandle`` cannot see its handshake): the operator's has every control;
the viewer's mirrors the scene and the panel and registers **no callback that
changes data** — only the per-client camera moves.

Tablet-first: one tab group with large buttons, nothing behind hover or a
keyboard shortcut; the live image and keyframes sit in the panel, the 3D
view fills the rest of the screen in portrait and landscape alike.

:class:`View` builds the tabs and draws the capture; its parts draw the result (:mod:`.draw_result`), the taps
and corrections (:mod:`.draw_taps`) and each client's own controls (:mod:`.draw_panels`).  They only draw and
forward: the decisions are the controller's (:mod:`.controller`), the sign-in's (:mod:`.session`) and the
records store's actions' (:mod:`.records_actions`); the words are :mod:`.presentation`'s.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import numpy as np

from .access import AccessGate
from .controller import AppController, Reply
from .draw_panels import ClientPanels
from .draw_result import ResultDrawing
from .draw_taps import TapControls
from .presentation import NO_RESULT_HTML, hints_html, sign_in_text, status_html, version_text
from .records_actions import RecordsActions
from .scene import LIGHT_POSITION, LIVE_CAMERA, R_WORLD_CAMERA, VIEW_FOV_RAD, WXYZ_WORLD_CAMERA
from .session import ClientSessions

#: width of the control panel docked at the right edge (CSS pixels): a portrait 10" tablet (800 px) keeps a
#: 3D view about 440 px wide beside it, nothing of the view is covered
PANEL_WIDTH_PX = 360


class View(ResultDrawing, TapControls, ClientPanels):
    """One server's scene and panel.  ``operator=False`` builds the viewer's, with no data-changing callbacks."""

    def __init__(
        self,
        server: Any,
        controller: AppController,
        *,
        operator: bool,
        about_html: str,
        viewer_gate: AccessGate | None = None,
        on_revoke_viewers: Callable[[], None] | None = None,
    ) -> None:
        import viser

        self.server = server
        self.c = controller
        self.operator = operator
        self.viewer_gate = viewer_gate
        self.on_revoke_viewers = on_revoke_viewers
        self.tap_mode = "off"
        self._tap_frame: int | None = None  # the keyframe whose image is shown for tapping (0-based)
        self._tap_zoom = False  # that image zoomed in on the wound
        self._tap_box: tuple[int, int, int, int] | None = None  # the pixels shown when zoomed in
        self._lock = threading.RLock()
        self._drawn_result: int | None = None
        self._preliminary_shown = False  # the panel and the 3D view hold a run's preliminary numbers
        self._result_nodes: list[Any] = []
        self._extra_nodes: list[Any] = []  # a keyframe shown for tapping, or two visits side by side
        #: who is signed in on each client, their sign-ins being checked, the audit rows (viser-free: session.py)
        self.sessions = ClientSessions(controller, self._origin)
        #: what the Session and History tabs do with the records store (viser-free: records_actions.py)
        self.actions = RecordsActions(controller, self.sessions)
        #: client id → that client's own Session/History controls (drawn only after it signed in; key None:
        #: the shared ones when there is no records store and so nothing to sign in to)
        self.panels: dict[int | None, SimpleNamespace] = {}

        server.gui.configure_theme(
            titlebar_content=viser.theme.TitlebarConfig(
                buttons=(viser.theme.TitlebarButton(text="Help", icon="Description", href="/woundview/help.html"),),
                image=viser.theme.TitlebarImage(
                    image_url_light="/woundview/logo.svg", image_url_dark=None, image_alt="woundview", href=None
                ),
            ),
            control_width="large",
            show_logo=False,
            show_share_button=False,
            brand_color=(11, 110, 138),
        )
        server.gui.main_panel.dock_right()  # beside the 3D view, never over it (portrait tablets)
        server.gui.main_panel.set_width(PANEL_WIDTH_PX)
        server.gui.set_panel_label("woundview — operator" if operator else "woundview — viewer (read only)")
        server.scene.set_up_direction("+z")
        # No image-based lighting: viser's client otherwise prefilters an HDR environment (PMREM) the first time
        # a page draws a mesh — one frame of 20–25 s in software WebGL on the loaded 2-core machine, the 16 s a
        # new viewer's 3D view stayed blank (issue 14; an isolated viser page with the 40k-face mesh: longest
        # frame 20–25 s with it, ≤ 1.1 s without). The meshes' glTF material is a smooth dielectric, which viser's
        # ambient and hemisphere lights leave black: one directional light from the camera's side instead, at π
        # so that a surface facing it shows its own colour (skin (200, 120, 100) drew (195, 143, 126); with the
        # environment it drew (144, 87, 81)).
        server.scene.configure_environment_map(None)
        server.scene.configure_default_lights(False)
        server.scene.add_light_directional("/light", intensity=math.pi, position=LIGHT_POSITION)
        server.initial_camera.position, server.initial_camera.look_at = LIVE_CAMERA
        server.initial_camera.up = (0.0, 0.0, 1.0)
        server.initial_camera.fov = VIEW_FOV_RAD
        self.world = server.scene.add_frame("/world", wxyz=WXYZ_WORLD_CAMERA, show_axes=False)
        self.live_handle = None

        gui = server.gui
        tabs = gui.add_tab_group()
        with tabs.add_tab("Capture", icon=viser.Icon.CAMERA):
            self.status = gui.add_html(status_html(controller, operator))
            if operator:
                self.btn_capture = gui.add_button("Capture", color="teal", icon=viser.Icon.PLAYER_RECORD)
                self.btn_finish = gui.add_button(
                    "Finish sweep", color="orange", icon=viser.Icon.PLAYER_STOP, visible=False
                )
                self.btn_live = gui.add_button("Back to live view", icon=viser.Icon.VIDEO, visible=False)
                self.btn_capture.on_click(self._on_capture)
                self.btn_finish.on_click(self._on_finish)
                self.btn_live.on_click(self._on_live)
            self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
            self.hints = gui.add_html(hints_html(controller))
            blank = np.full((240, 320, 3), 235, np.uint8)
            self.live_image = gui.add_image(blank, label="Camera (wound outlined)", format="jpeg", jpeg_quality=75)
            choices = getattr(controller.measure_fn, "meshers", None)  # set by ui.pipeline.default_pipeline
            if operator and choices and len(choices) > 1:
                with gui.add_folder("Advanced", expand_by_default=False):
                    dd = gui.add_dropdown("Mesher", tuple(choices), initial_value=next(iter(choices)))
                dd.on_update(lambda _e: setattr(controller.measure_fn, "mesher", choices[dd.value]))
        with tabs.add_tab("Result", icon=viser.Icon.RULER_MEASURE):
            self.measure_html = gui.add_html(NO_RESULT_HTML)
            self.version_md = gui.add_markdown("")
            if operator:
                # Save beside the numbers it saves (issue 14: it was on the Session tab); signing in is asked
                # for there when needed
                self.btn_save_result = gui.add_button(
                    "Save result…", color="teal", icon=viser.Icon.DEVICE_FLOPPY, disabled=True
                )
                self.btn_save_result.on_click(self._on_save)
                self.version_dd = gui.add_dropdown("Version shown", ("—",), initial_value="—", disabled=True)
                self.version_dd.on_update(self._on_version)
                self.tap = gui.add_button_group("Tap the surface to", ("Look", "Add region", "Remove region"))
                self.tap.on_click(self._on_tap_mode)
                self.tap_md = gui.add_markdown("Tap mode: **look** (taps do nothing).")
                # a tap previews its correction (the controller decides); Apply makes it a version
                self.preview_md = gui.add_markdown("")
                self.btn_apply = gui.add_button("Apply correction", icon=viser.Icon.CHECK, visible=False)
                self.btn_apply.on_click(self._on_apply)
                self.btn_discard = gui.add_button("Discard", icon=viser.Icon.X, visible=False)
                self.btn_discard.on_click(self._on_discard)
                self.btn_undo = gui.add_button("Undo last correction", icon=viser.Icon.ARROW_BACK_UP, disabled=True)
                self.btn_undo.on_click(self._on_undo)
                self.bed_dd = gui.add_dropdown("Wound bed measured", ("bed 1",), initial_value="bed 1", disabled=True)
                self.bed_dd.on_update(self._on_bed)
                self.head = gui.add_slider(
                    "Head direction (° clockwise from up)", min=0, max=345, step=15, initial_value=0, disabled=True
                )
                self.btn_head = gui.add_button("Apply head direction", icon=viser.Icon.ROTATE_CLOCKWISE, disabled=True)
                self.btn_head.on_click(self._on_head)
                # viser's panel images take no taps: a keyframe is shown in the 3D view instead, where a tap
                # on it is a ray that lands on one of its pixels
                self.kf_dd = gui.add_dropdown("Keyframe to tap", ("—",), initial_value="—", disabled=True)
                self.btn_kf_tap = gui.add_button("Tap on this keyframe's image", icon=viser.Icon.PHOTO, disabled=True)
                self.btn_kf_tap.on_click(self._on_keyframe_tap_view)
                # a small wound in a 640x480 frame is hard to hit with a finger: the image around it, enlarged
                self.btn_kf_zoom = gui.add_button("Zoom in on the wound", icon=viser.Icon.ZOOM_IN, visible=False)
                self.btn_kf_zoom.on_click(self._on_keyframe_zoom)
                self.btn_kf_back = gui.add_button("Back to the 3D surface", icon=viser.Icon.CUBE, visible=False)
                self.btn_kf_back.on_click(self._on_keyframe_back)
            self.kf_folder = gui.add_folder("Keyframes with masks", expand_by_default=True)
            self.kf_images: list[Any] = []
        if operator:
            # Nothing patient-related is drawn here for everyone: a connection that has not signed in sees the
            # sign-in and what it unlocks; each signed-in client gets its own controls (_build_panel).
            self.session_tab = tabs.add_tab("Session", icon=viser.Icon.USER)
            with self.session_tab:
                self.signed_md = gui.add_markdown(sign_in_text(controller.records is not None))
                # each connection gets its own sign-in button, which then says who is signed in on it
                # (_on_client_new, placed here by order); a shared one only without a records store (it says
                # there is nothing to sign in to)
                self.sign_in_order = self.signed_md.order + 0.1
                if controller.records is None:
                    self.btn_sign_in = gui.add_button("Sign in…", icon=viser.Icon.LOGIN)
                    self.btn_sign_in.on_click(self._on_sign_in)
                # the buttons are everyone's (they refuse until this client signed in); what they act on —
                # identifiers, earlier results — is each signed-in client's own, placed between them
                self.btn_save = gui.add_button(
                    "Save result…", color="teal", icon=viser.Icon.DEVICE_FLOPPY, disabled=True
                )
                self.btn_save.on_click(self._on_save)
                self.btn_viewer_link = gui.add_button("New viewer link", icon=viser.Icon.LINK)
                self.btn_viewer_link.on_click(self._on_viewer_link)
                self.btn_revoke = gui.add_button("End viewer access", color="red", icon=viser.Icon.LOCK)
                self.btn_revoke.on_click(self._on_revoke)
            self.history_tab = tabs.add_tab("History", icon=viser.Icon.CHART_LINE)
            with self.history_tab:
                self.history_note = gui.add_markdown("")  # the order anchor of each client's own note
            #: client id → that connection's own sign-in button and History note (it says who is signed in)
            self.who: dict[int, SimpleNamespace] = {}
            if controller.records is None:
                self.panels[None] = self._build_panel(gui)
            else:
                server.on_client_connect(self._on_client_new)
            server.on_client_disconnect(self._on_client_gone)
        server.on_client_connect(self._on_client_join)
        with tabs.add_tab("About", icon=viser.Icon.INFO_CIRCLE):
            gui.add_html(about_html)

        controller.subscribe(self._on_event)
        self._on_event("stage")

    # -- drawing ----------------------------------------------------------------------------------
    def _on_event(self, event: str) -> None:
        c = self.c
        if event == "cloud":
            if c.stage in ("live", "waiting", "capturing") and c.cloud is not None:
                pts, cols = c.cloud
                self.live_handle = self.server.scene.add_point_cloud(
                    "/world/live", points=pts, colors=cols, point_size=0.003, precision="float32", point_shape="circle"
                )
        elif event == "image":
            if c.image is not None:
                self.live_image.image = c.image
        elif event == "hints":
            self.hints.content = hints_html(c)
        elif event in ("stage", "progress"):
            self._draw_stage(event)
        elif event == "preliminary":
            self._draw_preliminary()
        elif event == "result":
            self._draw_result()
            self._draw_preview()
        elif event == "preview":
            self._draw_preview()
        elif event == "notice":
            self.version_md.content = version_text(c)
        elif event == "sessions" and self.operator:
            for p in list(self.panels.values()):
                self._refresh_sessions(p)

    def _draw_stage(self, event: str) -> None:
        c = self.c
        self.status.content = status_html(c, self.operator)
        busy = c.stage in ("waiting", "capturing", "processing")
        self.progress.visible = c.stage in ("waiting", "capturing", "processing")
        self.progress.value = float(c.progress[1] * 100)
        self.progress.animated = c.stage == "processing"
        if event != "stage":
            return
        showing_live = c.stage in ("live", "waiting", "capturing")
        if not showing_live and self.live_handle is not None:
            handle, self.live_handle = self.live_handle, None
            try:
                handle.remove()
            except RuntimeError:  # already replaced by a newer cloud
                pass
        if c.stage in ("waiting", "capturing") and self._result_nodes:
            self._clear_result()  # a new capture: the old result leaves the 3D view and the panel
        if c.stage == "failed" and self._preliminary_shown:
            self._clear_result()  # a run that failed after its preliminary numbers: none of them may stay shown
        for n in self._result_nodes:
            n.visible = not showing_live
        if self.operator:
            self.btn_capture.visible = c.stage not in ("waiting", "capturing")
            self.btn_capture.disabled = busy
            self.btn_finish.visible = c.stage in ("waiting", "capturing")
            self.btn_live.visible = c.stage in ("result", "failed")
            has = c.stage == "result" and c.result is not None
            self.btn_save.disabled = self.btn_save_result.disabled = not (has and c.capture is not None)
            for h in (self.version_dd, self.bed_dd, self.head, self.btn_head):
                h.disabled = not has
            can_tap = has and bool(c.result.view.keyframes) and c.remeasure_fn is not None and c.capture is not None
            self.kf_dd.disabled = self.btn_kf_tap.disabled = not can_tap
            if not has:
                self._clear_extra()

    # -- operator callbacks (never registered on the viewer's server) ----------------------------
    def _say(self, client: Any, reply: Reply) -> None:
        if client is None:
            return
        client.add_notification(
            "Done" if reply.ok else "Not possible",
            reply.message,
            auto_close_seconds=6.0,
            color="teal" if reply.ok else "orange",
        )

    def _on_capture(self, event) -> None:
        # the press shows at once (issue 14: ~10 s before anything changed on a loaded machine); the status line
        # and the cleared 3D view follow from the controller's "stage" event, the audit row last
        a = self.sessions.acting(event.client_id)
        reply = self.c.start_capture(who=f"{a.username} ({a.role})")
        if not reply.ok:  # a refusal is said; a capture that started shows itself (no "Done — Capture started.")
            self._say(event.client, reply)
            return
        self.sessions.audit(event.client_id, "capture_start")

    def _on_finish(self, event) -> None:
        reply = self.c.finish_sweep(by=f"operator {event.client_id}")
        if not reply.ok:
            self._say(event.client, reply)
        else:
            self.sessions.audit(event.client_id, "capture_finish")

    def _on_live(self, event) -> None:
        reply = self.c.go_live()
        self._say(event.client, reply)
        if reply.ok:
            self.sessions.audit(event.client_id, "back_to_live")

    def _on_version(self, event) -> None:
        if event.client is None or getattr(self, "_programmatic", False):  # our own update, not a pick
            return
        try:
            number = int(str(self.version_dd.value).split(" ")[0])
        except ValueError:
            return
        if self.c.result is not None and number != self.c.result.number:
            reply = self.c.select_version(number)
            if reply.ok:  # which version is shown decides which one a save makes current
                self.sessions.audit(event.client_id, "show_version", version=number)

    # -- who: a client's address, the origin its audit rows name ---------------------------------------
    def _origin(self, client_id: int) -> str:
        from .gated import client_address

        return client_address(self.server, client_id)


__all__ = ["View", "R_WORLD_CAMERA"]
