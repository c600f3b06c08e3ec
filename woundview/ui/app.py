"""The viser layer: draws the controller's state on the operator and viewer servers, forwards presses and taps.

Two servers, two roles (derived from which port was reached, since a viser
``ClientHandle`` cannot see its handshake): the operator's has every control;
the viewer's mirrors the scene and the panel and registers **no callback that
changes data** — only the per-client camera moves.

Tablet-first: one tab group with large buttons, nothing behind hover or a
keyboard shortcut; the live image and keyframes sit in the panel, the 3D
view fills the rest of the screen in portrait and landscape alike.
"""

from __future__ import annotations

import html
import logging
import math
import threading
import time
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import numpy as np

from .access import AccessGate
from .browser_mesh import BROWSER_MAX_FACES, browser_mesh, fine_mesh, label_anchor, shown_mesh, trimesh_of
from .controller import AppController, Reply, ResultView
from .live import overlay_mask, resize_width
from .presentation import (
    CAPTURING_HTML,
    NO_RESULT_HTML,
    field_hint,
    hints_html,
    measurement_html,
    preliminary_html,
    qr_image,
    signed_in_label,
    status_html,
    tap_mode_text,
    version_text,
)
from .records import EXPORT_FORMATS
from .records_actions import RecordsActions
from .session import ClientSessions

log = logging.getLogger(__name__)


# OpenCV camera frame (+X right, +Y down, +Z forward) → a z-up world for viser:
# world = (x, z, −y): the camera looks along +Y_world with +Z_world up.
R_WORLD_CAMERA = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
WXYZ_WORLD_CAMERA = (math.sqrt(0.5), -math.sqrt(0.5), 0.0, 0.0)  # rotation of −90° about X

BOUNDARY_COLOR = (20, 200, 255)
LENGTH_COLOR = (250, 200, 30)
WIDTH_COLOR = (80, 220, 120)


#: the script that brings a page to the Result tab with the panel scrolled to its top.  viser's dock tabs
#: activate on a tap's pointer gesture or on Enter (its keyboard handler): Enter is sent, again every 0.3 s until
#: the tab is selected (a page still busy drawing — or a new page still building its panel — misses a first
#: one), for at most 12 s so that a nurse's own choice of another tab is never overridden later; then every
#: scrolled box around the tab's content is scrolled back to its top.
RESULT_TAB_JS = """(() => { const t0 = Date.now();
  const go = () => {
    const tab = [...document.querySelectorAll('[role=tab]')].find((t) => t.textContent.trim() === 'Result');
    if (tab && tab.getAttribute('aria-selected') === 'true') {
      const panel = document.getElementById(tab.getAttribute('aria-controls')) || tab;
      for (let el = panel; el; el = el.parentElement) if (el.scrollTop > 0) el.scrollTop = 0;
      return;
    }
    if (tab) tab.dispatchEvent(new KeyboardEvent('keydown', {key: 'Enter', bubbles: true}));
    if (Date.now() - t0 < 12000) setTimeout(go, 300);
  };
  go(); setTimeout(() => { const tab = [...document.querySelectorAll('[role=tab]')].find((t) =>
    t.textContent.trim() === 'Result'); if (tab && tab.getAttribute('aria-selected') === 'true') go(); }, 1500);
})();"""


#: where every camera looks in the live view (world axes; the camera looks along +Y): from just behind the
#: camera at the protocol's working distance, so the live cloud fills the view centred (it sat in the upper half)
LIVE_CAMERA = ((0.0, -0.08, 0.0), (0.0, 0.45, 0.0))
#: the 3D view's vertical field of view (viser's default), restored after looking through a keyframe
VIEW_FOV_RAD = math.radians(50.0)
#: where the one light shines from (towards the origin, the reference camera): behind the camera, a little above
LIGHT_POSITION = (0.0, -1.0, 0.3)
#: the wound's diameter as a fraction of the canvas's narrower side when a result is framed
FRAME_FILL = 0.5
#: width of the control panel docked at the right edge (CSS pixels): a portrait 10" tablet (800 px) keeps a
#: 3D view about 440 px wide beside it, nothing of the view is covered
PANEL_WIDTH_PX = 360


class View:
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
                self.signed_md = gui.add_markdown(self._signed_text())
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

    def _draw_preliminary(self) -> None:
        """The outline and its numbers while the rest is computed: the panel (Result tab opened) and the outline
        in the 3D view, framed; the result's drawing replaces both."""
        c = self.c
        pre = c.preliminary
        if pre is None:
            return
        with self._lock:
            if self._drawn_result is not None:  # a result is already drawn: nothing preliminary about it
                return
            self.measure_html.content = preliminary_html(pre)
            self._preliminary_shown = True
            for n in self._result_nodes:
                n.remove()
            self._result_nodes = []
            if len(pre.boundary_m) >= 3:
                self._result_nodes.append(
                    self.server.scene.add_spline_catmull_rom(
                        "/world/result/boundary0", pre.boundary_m, closed=True, line_width=4.0, color=BOUNDARY_COLOR
                    )
                )
                self._frame_wound(SimpleNamespace(boundary_m=[pre.boundary_m]))
        self._show_result_tab()

    def _draw_result(self) -> None:
        import viser.transforms as tf

        c = self.c
        cur = c.result
        if cur is None:
            return
        rv = cur.view

        # the numbers first (issue 14: a nurse waits for the area, not for the mesh), then the mesh: a coarse one
        # made in a fraction of a second, swapped for the finer one when it is ready (_send_fine_mesh) — while
        # the shown nodes stay: removing them first left the 3D view empty (a reopened visit, a new version)
        with self._lock:
            self.measure_html.content = measurement_html(rv, f"{cur.number} — {cur.label}", cur.processing_s)
            self.version_md.content = version_text(c)
        new_sweep = self._drawn_result is None and cur.label == "automatic"
        if new_sweep and c.stage == "result":
            self._show_result_tab()
        verts, faces, colors = self._browser_mesh(cur)
        tm = trimesh_of(verts, faces, colors)
        frustum_images = [resize_width(overlay_mask(kf.color, kf.mask), 160) for kf in rv.keyframes]
        with self._lock:
            self._drawn_result = id(cur)
            self._preliminary_shown = False
            for n in self._result_nodes:
                n.remove()
            self._result_nodes = []
            sc = self.server.scene
            mesh_h = sc.add_mesh_trimesh("/world/result/mesh", tm)
            self._result_nodes.append(mesh_h)
            if self.operator:
                mesh_h.on_click(self._on_mesh_click)
            for i, loop in enumerate(rv.boundary_m):
                if len(loop) >= 3:
                    self._result_nodes.append(
                        sc.add_spline_catmull_rom(
                            f"/world/result/boundary{i}",
                            np.asarray(loop, float),
                            closed=True,
                            line_width=4.0,
                            color=BOUNDARY_COLOR,
                        )
                    )
            m = rv.measurements
            for name, axis, color, value in (
                ("length", rv.length_axis_m, LENGTH_COLOR, m.length_mm),
                ("width", rv.width_axis_m, WIDTH_COLOR, m.width_mm),
            ):
                if axis is None:
                    continue
                a = np.asarray(axis, np.float32).reshape(1, 2, 3)
                self._result_nodes.append(
                    sc.add_line_segments(f"/world/result/{name}", a, colors=color, line_width=4.0)
                )
                text = f"{name.capitalize()} {value:.1f} mm" if value is not None else name.capitalize()
                self._result_nodes.append(
                    sc.add_label(f"/world/result/{name}_label", text, position=tuple(label_anchor(a[0]).tolist()))
                )
            K = rv.intrinsics
            fov = 2 * math.atan2(K.height / 2, K.fy)
            for i, (kf, img) in enumerate(zip(rv.keyframes, frustum_images)):
                T = np.asarray(kf.T_reference_keyframe, float)
                self._result_nodes.append(
                    sc.add_camera_frustum(
                        f"/world/result/kf{i}",
                        fov=fov,
                        aspect=K.width / K.height,
                        scale=0.02,
                        image=img,
                        format="jpeg",
                        wxyz=tf.SO3.from_matrix(T[:3, :3]).wxyz,
                        position=T[:3, 3],
                        color=(11, 110, 138),
                        thickness=0.0008,
                    )
                )
            showing_live = c.stage in ("live", "waiting", "capturing")
            for n in self._result_nodes:
                n.visible = not showing_live
            self._frame_wound(rv)
            self._draw_keyframe_images(rv)
            if self.operator:
                self._clear_extra()
                for p in list(self.panels.values()):
                    p.btn_cmp_back.visible = False
                kf_opts = tuple(f"Keyframe {i + 1} (frame {kf.index})" for i, kf in enumerate(rv.keyframes)) or ("—",)
                self.kf_dd.options = kf_opts
                self.kf_dd.value = kf_opts[0]
                labels = tuple(f"{v.number} — {v.label}" for v in c.versions)
                self._programmatic = True  # a new options list resets the value: not the operator's choice
                try:
                    self.version_dd.options = labels
                    self.version_dd.value = labels[c.current]
                    beds = tuple(f"bed {i + 1}" for i in range(max(1, rv.n_beds)))
                    self.bed_dd.options = beds
                    self.bed_dd.value = beds[min(rv.bed, len(beds) - 1)]
                finally:
                    self._programmatic = False
                self.head.value = int(round(math.degrees(rv.head_angle_rad))) % 360
            self._draw_stage("stage")
        if getattr(cur, "_browser_mesh_fine", None) is not True:
            threading.Thread(target=self._send_fine_mesh, args=(cur,), name="woundview-fine-mesh", daemon=True).start()

    def _send_fine_mesh(self, cur) -> None:
        """Replace the coarse mesh of the shown version ``cur`` by the finer one (made once for both servers)."""
        try:
            fine = fine_mesh(cur)
            if fine is None:
                return
            tm = trimesh_of(*fine)
            with self._lock:
                if self.c.result is not cur or self._drawn_result != id(cur):
                    return  # another version (or a new capture) is shown meanwhile
                old = [n for n in self._result_nodes if n.name == "/world/result/mesh"]
                mesh_h = self.server.scene.add_mesh_trimesh("/world/result/mesh", tm)  # replaces it in place
                mesh_h.visible = self.c.stage not in ("live", "waiting", "capturing") and self._tap_frame is None
                if self.operator:
                    mesh_h.on_click(self._on_mesh_click)
                self._result_nodes = [mesh_h if n in old else n for n in self._result_nodes]
        except Exception:
            log.warning("the finer browser mesh failed", exc_info=True)

    def _show_result_tab(self, clients: list[Any] | None = None) -> None:
        """Every client of this server (or ``clients``) to the Result tab, scrolled to its top (a sweep's numbers
        arrived: issue 14, they were one more tap away, and on a portrait tablet the panel could keep the scroll
        of the tab before, hiding the verdict).  viser 1.1.1 has no property for a tab group's active tab; its
        client runs a script sent by the server (RunJavascriptMessage, which viser itself uses to load Plotly)."""
        from viser._messages import RunJavascriptMessage

        targets = list(self.server.get_clients().values()) if clients is None else clients
        for client in targets:
            try:
                client._websock_connection.queue_message(RunJavascriptMessage(source=RESULT_TAB_JS))
            except Exception:
                log.debug("could not open the Result tab", exc_info=True)

    def _on_client_join(self, client) -> None:
        """A page that connects while a result is shown (a second viewer, a reload) opens on the Result tab."""
        if self.c.stage == "result" and self.c.result is not None:
            self._show_result_tab([client])

    def _clear_result(self) -> None:
        """A new capture began: remove the shown result's nodes, say where its numbers will come, and bring every
        camera back to the live view's framing."""
        with self._lock:
            for n in self._result_nodes:
                try:
                    n.remove()
                except RuntimeError:  # already gone
                    pass
            self._result_nodes = []
            self._drawn_result = None
            self._preliminary_shown = False
            self.measure_html.content = (
                NO_RESULT_HTML if self.c.stage not in ("waiting", "capturing") else CAPTURING_HTML
            )
            self.version_md.content = ""
            for h in self.kf_images:
                h.remove()
            self.kf_images = []
        init = self.server.initial_camera
        init.position, init.look_at = LIVE_CAMERA
        for client in self.server.get_clients().values():
            try:
                if abs(client.camera.fov - VIEW_FOV_RAD) > 1e-3:
                    client.camera.fov = VIEW_FOV_RAD
                client.camera.up_direction = (0.0, 0.0, 1.0)
                client.camera.position, client.camera.look_at = LIVE_CAMERA
            except Exception:
                log.debug("camera move failed", exc_info=True)

    def _browser_mesh(self, cur) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The version's mesh for browsers (:func:`woundview.ui.browser_mesh.shown_mesh`; a seam for the tests)."""
        return shown_mesh(cur)

    def _frame_wound(self, rv: ResultView) -> None:
        """Bring every client's camera to the wound, on its line of sight from the reference camera.

        The distance makes the wound fill about half of the canvas's narrower
        side (a portrait tablet's width), never closer than 8 cm.
        """
        if not rv.boundary_m or len(rv.boundary_m[0]) < 3:
            return
        loop = np.asarray(rv.boundary_m[0], float)
        c = loop.mean(axis=0)
        radius = float(np.max(np.linalg.norm(loop - c, axis=1)))
        dist = float(np.linalg.norm(c))
        if dist <= 0.05:
            return
        look = tuple((R_WORLD_CAMERA @ c).tolist())

        def eye(aspect: float, fov: float) -> tuple:
            half = math.atan(math.tan(fov / 2) * min(1.0, aspect if aspect > 0 else 1.0))  # narrower half-angle
            d = min(dist, max(0.08, radius / math.tan(half) / FRAME_FILL))
            return tuple((R_WORLD_CAMERA @ (c * (dist - d) / dist)).tolist())

        self.server.initial_camera.look_at = look
        self.server.initial_camera.position = eye(1.0, VIEW_FOV_RAD)
        for client in self.server.get_clients().values():
            try:
                cam = client.camera
                aspect = cam.aspect if cam._state.image_height else 1.0
                if abs(cam.fov - VIEW_FOV_RAD) > 1e-3:  # back from looking through a keyframe
                    cam.fov = VIEW_FOV_RAD
                cam.up_direction = (0.0, 0.0, 1.0)
                cam.position = eye(aspect, VIEW_FOV_RAD)
                cam.look_at = look
            except Exception:
                log.warning("camera move failed", exc_info=True)

    def _draw_keyframe_images(self, rv: ResultView) -> None:
        for h in self.kf_images:
            h.remove()
        self.kf_images = []
        with self.kf_folder:
            for i, kf in enumerate(rv.keyframes):
                img = resize_width(overlay_mask(kf.color, kf.mask), 320)
                self.kf_images.append(
                    self.server.gui.add_image(
                        img, label=f"Keyframe {i + 1} (frame {kf.index})", format="jpeg", jpeg_quality=80
                    )
                )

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

    def _on_tap_mode(self, event) -> None:
        self.tap_mode = {"Look": "off", "Add region": "add", "Remove region": "remove"}[event.target.value]
        self._show_tap_mode()

    def _show_tap_mode(self) -> None:
        """The "Tap mode" line from the state it describes (set wherever the mode or the tapped image changes)."""
        if self.operator:
            zoomed = self._tap_frame is not None and self._tap_box is not None
            self.tap_md.content = tap_mode_text(self.tap_mode, self._tap_frame, zoomed)

    def _on_mesh_click(self, event) -> None:
        from .edits import ray_mesh_hit

        if self.tap_mode == "off" or self.c.result is None or self.c.stage != "result" or self._tap_frame is not None:
            return  # the surface is hidden (live view, a keyframe or two visits shown): a click on it is forged
        o = R_WORLD_CAMERA.T @ np.asarray(event.ray_origin, float)
        d = R_WORLD_CAMERA.T @ np.asarray(event.ray_direction, float)
        hit = ray_mesh_hit(self.c.result.view.mesh, o, d)
        if hit is None:
            self._say(event.client, Reply(False, "The tap missed the surface."))
            return
        reply = self.c.preview_at_point(hit, self.tap_mode, actor=self.sessions.actor_of(event.client_id))
        self._say(event.client, reply)
        self._pending_how = {"how": "surface tap", "mode": self.tap_mode}

    # -- tapping a keyframe image (viser's panel images take no taps) ---------------------------------
    #: distance in front of the keyframe's camera at which its image is drawn for tapping (metres)
    TAP_PLANE_M = 0.05

    def _on_keyframe_tap_view(self, event) -> None:
        """Look through the chosen keyframe's camera at its image (with the mask), drawn on a plane that fills
        the view; a tap on it is a ray that meets the plane at one pixel."""
        cur = self.c.result
        if cur is None or not cur.view.keyframes:
            return
        try:
            k = int(str(self.kf_dd.value).split(" ")[1]) - 1
        except (IndexError, ValueError):
            return
        if not 0 <= k < len(cur.view.keyframes):
            return
        self._tap_zoom = False
        # a tap on the image must never act by a mode chosen earlier for the surface (issue 14: it kept it
        # silently): the image opens in "look", and the line asks for Add or Remove first
        self.tap_mode = "off"
        self._show_tap_image(k)

    def _on_keyframe_zoom(self, event) -> None:
        k = self._tap_frame
        if k is None or self.c.result is None:
            return
        self._tap_zoom = not self._tap_zoom
        self._show_tap_image(k)
        if self._tap_zoom and self._tap_box is None:
            self._tap_zoom = False
            self._say(
                event.client, Reply(False, "No wound outlined on this image to zoom in on: the whole image is shown.")
            )

    def _show_tap_image(self, k: int) -> None:
        """Keyframe ``k``'s image, whole or (``_tap_zoom``) cropped around the wound, drawn where those pixels
        lie on the plane ``TAP_PLANE_M`` in front of its camera — so a tap maps to the same full-frame pixel
        either way — and every client's camera looking through it."""
        import viser.transforms as tf

        from .edits import crop_on_plane, wound_crop

        cur = self.c.result
        kf, K, d = cur.view.keyframes[k], cur.view.intrinsics, self.TAP_PLANE_M
        T = np.asarray(kf.T_reference_keyframe, float)
        self._clear_extra()  # a keyframe image shown before, or visits side by side
        for n in self._result_nodes:
            n.visible = False
        box = wound_crop(kf.mask) if self._tap_zoom else None
        self._tap_box = box
        full = (0, 0, K.width, K.height)
        u0, v0, u1, v1 = box or full
        centre, w_m, h_m = crop_on_plane(box or full, K, d)
        # the outline only, no tint: the tissue's own colour is what a nurse judges the edge by (issue 14)
        img = overlay_mask(kf.color, kf.mask, alpha=0.0)[v0:v1, u0:u1]
        img = resize_width(img, 960) if box is None else img
        h = self.server.scene.add_image(
            "/world/tap_image",
            img,
            render_width=w_m,
            render_height=h_m,
            format="jpeg",
            jpeg_quality=85,
            wxyz=tf.SO3.from_matrix(T[:3, :3]).wxyz,
            position=tuple((T[:3, :3] @ centre + T[:3, 3]).tolist()),
        )
        h.on_click(self._on_image_click)
        self._extra_nodes.append(h)
        self._tap_frame = k
        eye = R_WORLD_CAMERA @ T[:3, 3]
        look = R_WORLD_CAMERA @ (T[:3, :3] @ (centre / d * 0.3) + T[:3, 3])
        up = R_WORLD_CAMERA @ (T[:3, :3] @ np.array([0.0, -1.0, 0.0]))
        for client in self.server.get_clients().values():
            try:
                cam = client.camera
                aspect = cam.aspect if cam._state.image_height else K.width / K.height
                half_v = max(h_m / 2 / d, w_m / 2 / d / max(aspect, 1e-3))
                cam.fov = 2 * math.atan(half_v * 1.04)
                cam.up_direction = tuple(up.tolist())
                cam.position = tuple(eye.tolist())
                cam.look_at = tuple(look.tolist())
            except Exception:
                log.debug("camera move failed", exc_info=True)
        self.btn_kf_back.visible = True
        self.btn_kf_zoom.visible = True
        self.btn_kf_zoom.label = "Show the whole image" if box is not None else "Zoom in on the wound"
        self._show_tap_mode()

    def _on_image_click(self, event) -> None:
        from ..types import apply, invert_rigid
        from .edits import pixel_from_ray_on_plane

        cur, k = self.c.result, getattr(self, "_tap_frame", None)
        if cur is None or k is None or self.tap_mode == "off":
            if self.tap_mode == "off":
                self._say(event.client, Reply(False, "Choose Add region or Remove region, then tap the image."))
            return
        T = np.asarray(cur.view.keyframes[k].T_reference_keyframe, float)
        T_kf_ref = invert_rigid(T)
        o = apply(T_kf_ref, (R_WORLD_CAMERA.T @ np.asarray(event.ray_origin, float))[None])[0]
        dvec = T_kf_ref[:3, :3] @ (R_WORLD_CAMERA.T @ np.asarray(event.ray_direction, float))
        px = pixel_from_ray_on_plane(o, dvec, self.TAP_PLANE_M, cur.view.intrinsics)
        if px is None:
            self._say(event.client, Reply(False, "The tap missed the image."))
            return
        reply = self.c.preview_at_pixel(k, px[0], px[1], self.tap_mode, actor=self.sessions.actor_of(event.client_id))
        self._say(event.client, reply)
        self._pending_how = {"how": "keyframe tap", "keyframe": k + 1, "mode": self.tap_mode}

    # -- a previewed correction: Apply, Discard, Undo (the decisions are the controller's) -----------------
    def _draw_preview(self) -> None:
        if not self.operator:
            return
        p = self.c.pending
        self.preview_md.content = self.c.preview_text()
        self.btn_apply.visible = self.btn_discard.visible = p is not None
        if p is not None:
            self.btn_apply.label = "Confirm: apply this large change" if p.armed else "Apply correction"
        self.btn_undo.disabled = not (p is not None or len(self.c.versions) > 1)
        for n in getattr(self, "_preview_nodes", []):
            n.remove()
        self._preview_nodes = []
        if p is not None:  # the outline it would give, beside the shown one
            for i, loop in enumerate(p.view.boundary_m):
                if len(loop) >= 3:
                    self._preview_nodes.append(
                        self.server.scene.add_spline_catmull_rom(
                            f"/world/preview/boundary{i}",
                            np.asarray(loop, float),
                            closed=True,
                            line_width=5.0,
                            color=(255, 210, 0),
                        )
                    )

    def _on_apply(self, event) -> None:
        reply = self.c.apply_correction(self.sessions.actor_of(event.client_id))
        self._say(event.client, reply)
        if reply.ok:
            self.sessions.audit(event.client_id, "correct_segmentation", **getattr(self, "_pending_how", {}))
        else:
            self._draw_preview()

    def _on_discard(self, event) -> None:
        self._say(event.client, self.c.discard_correction())

    def _on_undo(self, event) -> None:
        reply = self.c.undo_correction(self.sessions.actor_of(event.client_id))
        self._say(event.client, reply)
        if reply.ok:
            self.sessions.audit(
                event.client_id, "undo_correction", version=self.c.result.number if self.c.result else None
            )

    def _on_bed(self, event) -> None:
        if event.client is None or getattr(self, "_programmatic", False):  # our own update, not a pick
            return
        try:
            bed = int(str(self.bed_dd.value).split(" ")[1]) - 1
        except (IndexError, ValueError):
            return
        if self.c.result is not None and bed != self.c.result.view.bed:
            self._pending_how = {"how": "bed", "bed": bed + 1}  # audited when a confirmed Apply makes it
            reply = self.c.choose_bed(bed, self.sessions.actor_of(event.client_id))
            self._say(event.client, reply)
            if reply.ok:
                self.sessions.audit(event.client_id, "choose_bed", bed=bed + 1)

    def _on_head(self, event) -> None:
        self._pending_how = {"how": "head direction", "degrees": int(self.head.value)}
        reply = self.c.turn_head(math.radians(float(self.head.value)), self.sessions.actor_of(event.client_id))
        self._say(event.client, reply)
        if reply.ok:
            self.sessions.audit(event.client_id, "set_head_direction", degrees=int(self.head.value))

    # -- who: sign-in and the audit log ------------------------------------------------------------
    def _origin(self, client_id: int) -> str:
        from .gated import client_address

        return client_address(self.server, client_id)

    def _signed_text(self) -> str:
        """The shared line above "Sign in…": never who is signed in (every operator connection sees it)."""
        if self.c.records is None:
            return "No records store: results are saved as session folders."
        return (
            "Signing in unlocks saving results, earlier results, a wound's history and exports, and viewer "
            "links. Each device signs in for itself."
        )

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
                typed_name = str(name.value)

                def job() -> None:
                    check(typed_name, typed_pin, self._origin(cid))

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

    def _clear_extra(self) -> None:
        """Remove a keyframe image shown for tapping, or two visits side by side (taps go to the surface again)."""
        for n in self._extra_nodes:
            try:
                n.remove()
            except RuntimeError:
                pass
        self._extra_nodes = []
        if self.operator and self._tap_frame is not None:
            self._tap_frame = None
            self.btn_kf_back.visible = self.btn_kf_zoom.visible = False
            self._show_tap_mode()

    def _on_back_to_result(self, event) -> None:
        """Back from a keyframe shown for tapping, or from two visits side by side, to the shown result."""
        self._clear_extra()
        p = self._panel(event)
        if p is not None:
            p.btn_cmp_back.visible = False
        for n in self._result_nodes:
            n.visible = self.c.stage not in ("live", "waiting", "capturing")
        if self.c.result is not None:
            self._frame_wound(self.c.result.view)

    _on_keyframe_back = _on_compare_back = _on_back_to_result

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


class LiveFeed:
    """Runs the source in a thread (frames → controller) and the overlay at its own slower rate."""

    def __init__(self, source: Any, controller: AppController) -> None:
        self.source = source
        self.c = controller
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._frames, name="woundview-feed", daemon=True),
            threading.Thread(target=self._overlay, name="woundview-overlay", daemon=True),
        ]
        self.error: str | None = None

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        self._stop.set()

    def _frames(self) -> None:
        from ..errors import WoundviewError

        try:
            for frame in self.source:
                if self._stop.is_set():
                    break
                self.c.on_frame(frame)
        except WoundviewError as exc:
            self.error = str(exc)
            log.error("the camera stopped: %s", exc)
            self.c.source_failed(str(exc))
        except Exception as exc:
            log.exception("the frame source failed")
            self.error = str(exc)
            self.c.source_failed(f"{type(exc).__name__}: {exc}")

    def _overlay(self) -> None:
        period = 1.0 / self.c.live_config.image_hz
        while not self._stop.is_set():
            t0 = time.monotonic()
            if self.c.stage in ("live", "waiting", "capturing"):
                try:
                    self.c.refresh_overlay()
                except Exception:
                    log.exception("overlay failed")
            self._stop.wait(max(0.05, period - (time.monotonic() - t0)))


__all__ = ["View", "LiveFeed", "R_WORLD_CAMERA"]
