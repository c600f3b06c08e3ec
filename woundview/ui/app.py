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
from typing import Any, Callable

import numpy as np

from ..types import MEASUREMENT_KEYS
from .access import AccessGate
from .controller import AppController, Reply, ResultView
from .live import overlay_mask, resize_width

log = logging.getLogger(__name__)

# OpenCV camera frame (+X right, +Y down, +Z forward) → a z-up world for viser:
# world = (x, z, −y): the camera looks along +Y_world with +Z_world up.
R_WORLD_CAMERA = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
WXYZ_WORLD_CAMERA = (math.sqrt(0.5), -math.sqrt(0.5), 0.0, 0.0)  # rotation of −90° about X

WOUND_TINT = np.array([230, 70, 60], np.float32)
BOUNDARY_COLOR = (20, 200, 255)
LENGTH_COLOR = (250, 200, 30)
WIDTH_COLOR = (80, 220, 120)

STAGE_TEXT = {
    "live": ("ok", "Live"),
    "waiting": ("busy", "Capture starting"),
    "capturing": ("busy", "Capturing"),
    "processing": ("busy", "Measuring"),
    "result": ("ok", "Result"),
    "failed": ("failed", "Not measured"),
}
ROWS = [  # (label, key, unit, scale from the mm-based value)
    ("Area", "area_mm2", "cm²", 0.01),
    ("Area", "area_mm2", "mm²", 1.0),
    ("Perimeter", "perimeter_mm", "mm", 1.0),
    ("Length", "length_mm", "mm", 1.0),
    ("Width", "width_mm", "mm", 1.0),
    ("Depth (max)", "max_depth_mm", "mm", 1.0),
    ("Depth (mean)", "mean_depth_mm", "mm", 1.0),
    ("Volume", "volume_mm3", "cm³", 0.001),
]


def fmt(v: float | None, u: float | None, scale: float, digits: int) -> str:
    if v is None:
        return "—"
    s = f"{v * scale:.{digits}f}"
    if u is not None:
        s += f" ± {u * scale:.{digits}f}"
    return s


def measurement_html(rv: ResultView, version_label: str, processing_s: float | None) -> str:
    m = rv.measurements
    q = m.quality
    reasons = "".join(f"<li>{html.escape(r)}</li>" for r in q.reasons)
    status_word = {"ok": "OK", "low_confidence": "Low confidence", "rejected": "Rejected — retake"}[q.status]
    unc = m.uncertainty or {}
    rows = []
    lwd = "—"
    if m.length_mm is not None and m.width_mm is not None:
        depth = m.max_depth_mm if m.max_depth_mm is not None else 0.0
        lwd = f"{m.length_mm / 10:.1f} × {m.width_mm / 10:.1f} × {depth / 10:.1f} cm"
    rows.append(f"<tr><th>L × W × D</th><td class='num'>{lwd}</td></tr>")
    for label, key, unit, scale in ROWS:
        digits = 2 if unit in ("cm²", "cm³") else (0 if unit == "mm²" else 1)
        rows.append(f"<tr><th>{label} ({unit})</th><td class='num'>"
                    f"{fmt(getattr(m, key), unc.get(key), scale, digits)}</td></tr>")
    if m.box_length_mm is not None:
        rows.append(f"<tr><th>Box L × W × D (mm)</th><td class='num'>{m.box_length_mm:.1f} × "
                    f"{(m.box_width_mm or 0):.1f} × {(m.box_depth_mm or 0):.1f}</td></tr>")
    extra = f"<p>Version: {html.escape(version_label)}"
    if processing_s is not None:
        extra += f" · processing {processing_s:.1f} s"
    extra += "</p>"
    return (f"<div class='woundview-measure'><div class='woundview-status {q.status}' data-testid='quality'>"
            f"<b>Quality: {status_word}</b>{'<ul>' + reasons + '</ul>' if reasons else ''}</div>"
            f"<table data-testid='measurements'>{''.join(rows)}</table>{extra}</div>")


def hints_html(controller: AppController) -> str:
    h = controller.hints
    if h is None:
        return "<ul class='woundview-hints'><li>Waiting for the camera…</li></ul>"
    items = "".join(f"<li class='{'good' if i.ok else 'bad'}'>{html.escape(i.text)}</li>" for i in h.items)
    return f"<ul class='woundview-hints' data-testid='hints'>{items}</ul>"


def status_html(controller: AppController) -> str:
    cls, word = STAGE_TEXT[controller.stage]
    msg, frac = controller.progress
    detail = html.escape(controller.message)
    if controller.stage in ("capturing", "processing") and msg:
        detail += f"<br><small>{html.escape(msg)} ({frac * 100:.0f} %)</small>"
    return (f"<div class='woundview-status {cls}' data-testid='status' data-stage='{controller.stage}'>"
            f"<b>{word}.</b> {detail}</div>")


def qr_image(text: str, scale: int = 6) -> np.ndarray:
    """A QR code of ``text`` as an RGB image (black on white, 4-module quiet zone)."""
    import segno

    m = np.array([[bool(c) for c in row] for row in segno.make(text, error="m").matrix], bool)
    m = np.pad(m, 4)
    img = np.where(np.kron(m, np.ones((scale, scale), bool)), 0, 255).astype(np.uint8)
    return np.repeat(img[:, :, None], 3, axis=2)


def tinted_vertex_colors(rv: ResultView) -> np.ndarray:
    mesh = rv.mesh
    base = (mesh.vertex_colors.astype(np.float32) if mesh.vertex_colors is not None
            else np.full((mesh.n_vertices, 3), 200, np.float32))
    if rv.face_labels is not None and rv.face_labels.any():
        wound_v = np.zeros(mesh.n_vertices, bool)
        wound_v[mesh.faces[rv.face_labels].reshape(-1)] = True
        base[wound_v] = base[wound_v] * 0.45 + WOUND_TINT * 0.55
    return base.clip(0, 255).astype(np.uint8)


def facing_camera(mesh) -> np.ndarray:
    """Faces wound so that each faces the reference camera at the origin (viser draws front faces only)."""
    tri = mesh.vertices_m[mesh.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    away = np.einsum("ij,ij->i", n, tri.mean(axis=1)) > 0
    faces = mesh.faces.copy()
    faces[away] = faces[away][:, ::-1]
    return faces


class View:
    """One server's scene and panel.  ``operator=False`` builds the viewer's, with no data-changing callbacks."""

    def __init__(self, server: Any, controller: AppController, *, operator: bool, about_html: str,
                 viewer_gate: AccessGate | None = None, on_revoke_viewers: Callable[[], None] | None = None) -> None:
        import viser

        self.server = server
        self.c = controller
        self.operator = operator
        self.viewer_gate = viewer_gate
        self.on_revoke_viewers = on_revoke_viewers
        self.tap_mode = "off"
        self._lock = threading.Lock()
        self._drawn_result: int | None = None
        self._result_nodes: list[Any] = []

        server.gui.configure_theme(
            titlebar_content=viser.theme.TitlebarConfig(
                buttons=(viser.theme.TitlebarButton(text="Help", icon="Description", href="/woundview/help.html"),),
                image=viser.theme.TitlebarImage(image_url_light="/woundview/logo.svg", image_url_dark=None,
                                                image_alt="woundview", href=None)),
            control_width="large", show_logo=False, show_share_button=False, brand_color=(11, 110, 138))
        server.gui.set_panel_label("woundview — operator" if operator else "woundview — viewer (read only)")
        server.scene.set_up_direction("+z")
        server.initial_camera.position = (0.0, -0.12, 0.10)
        server.initial_camera.look_at = (0.0, 0.3, 0.0)
        server.initial_camera.up = (0.0, 0.0, 1.0)
        self.world = server.scene.add_frame("/world", wxyz=WXYZ_WORLD_CAMERA, show_axes=False)
        self.live_handle = None

        gui = server.gui
        tabs = gui.add_tab_group()
        with tabs.add_tab("Capture", icon=viser.Icon.CAMERA):
            self.status = gui.add_html(status_html(controller))
            if operator:
                self.btn_capture = gui.add_button("Capture", color="teal", icon=viser.Icon.PLAYER_RECORD)
                self.btn_finish = gui.add_button("Finish sweep", color="orange", icon=viser.Icon.PLAYER_STOP,
                                                 visible=False)
                self.btn_live = gui.add_button("Back to live view", icon=viser.Icon.VIDEO, visible=False)
                self.btn_capture.on_click(self._on_capture)
                self.btn_finish.on_click(self._on_finish)
                self.btn_live.on_click(self._on_live)
            self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
            self.hints = gui.add_html(hints_html(controller))
            blank = np.full((240, 320, 3), 235, np.uint8)
            self.live_image = gui.add_image(blank, label="Camera (wound outlined)", format="jpeg", jpeg_quality=75)
        with tabs.add_tab("Result", icon=viser.Icon.RULER_MEASURE):
            self.measure_html = gui.add_html("<p>No result yet: capture first.</p>")
            self.version_md = gui.add_markdown("")
            if operator:
                self.version_dd = gui.add_dropdown("Version shown", ("—",), initial_value="—", disabled=True)
                self.version_dd.on_update(self._on_version)
                self.tap = gui.add_button_group("Tap the surface to", ("Look", "Add region", "Remove region"))
                self.tap.on_click(self._on_tap_mode)
                self.tap_md = gui.add_markdown("Tap mode: **look** (taps do nothing).")
                self.bed_dd = gui.add_dropdown("Wound bed measured", ("bed 1",), initial_value="bed 1",
                                               disabled=True)
                self.bed_dd.on_update(self._on_bed)
                self.head = gui.add_slider("Head direction (° clockwise from up)", min=0, max=345, step=15,
                                           initial_value=0, disabled=True)
                self.btn_head = gui.add_button("Apply head direction", icon=viser.Icon.ROTATE_CLOCKWISE,
                                               disabled=True)
                self.btn_head.on_click(self._on_head)
            self.kf_folder = gui.add_folder("Keyframes with masks", expand_by_default=True)
            self.kf_images: list[Any] = []
        if operator:
            with tabs.add_tab("Session", icon=viser.Icon.USER):
                self.patient = gui.add_text("Patient identifier", initial_value="")
                self.wound = gui.add_text("Wound identifier", initial_value="")
                self.btn_save = gui.add_button("Save result…", color="teal", icon=viser.Icon.DEVICE_FLOPPY,
                                               disabled=True)
                self.btn_save.on_click(self._on_save)
                self.saved_md = gui.add_markdown("")
                gui.add_divider()
                self.sessions_dd = gui.add_dropdown("Earlier results", ("—",), initial_value="—")
                self.btn_reopen = gui.add_button("Reopen", icon=viser.Icon.FOLDER_OPEN)
                self.btn_reopen.on_click(self._on_reopen)
                gui.add_divider()
                self.btn_viewer_link = gui.add_button("New viewer link", icon=viser.Icon.LINK)
                self.btn_viewer_link.on_click(self._on_viewer_link)
                self.btn_revoke = gui.add_button("End viewer access", color="red", icon=viser.Icon.LOCK)
                self.btn_revoke.on_click(self._on_revoke)
                self._refresh_sessions()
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
                    "/world/live", points=pts, colors=cols, point_size=0.003, precision="float32",
                    point_shape="circle")
        elif event == "image":
            if c.image is not None:
                self.live_image.image = c.image
        elif event == "hints":
            self.hints.content = hints_html(c)
        elif event in ("stage", "progress"):
            self._draw_stage(event)
        elif event == "result":
            self._draw_result()
        elif event == "sessions" and self.operator:
            self._refresh_sessions()

    def _draw_stage(self, event: str) -> None:
        c = self.c
        self.status.content = status_html(c)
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
        for n in self._result_nodes:
            n.visible = not showing_live
        if self.operator:
            self.btn_capture.visible = c.stage not in ("waiting", "capturing")
            self.btn_capture.disabled = busy
            self.btn_finish.visible = c.stage in ("waiting", "capturing")
            self.btn_live.visible = c.stage in ("result", "failed")
            has = c.stage == "result" and c.result is not None
            self.btn_save.disabled = not (has and c.capture is not None)
            for h in (self.version_dd, self.bed_dd, self.head, self.btn_head):
                h.disabled = not has

    def _draw_result(self) -> None:
        import viser.transforms as tf

        c = self.c
        cur = c.result
        if cur is None:
            return
        rv = cur.view
        with self._lock:
            self.measure_html.content = measurement_html(rv, f"{cur.number} — {cur.label}", cur.processing_s)
            self.version_md.content = (f"**{len(c.versions)} version(s)**; the automatic one (1) is kept."
                                       if len(c.versions) > 1 else "")
            for n in self._result_nodes:
                n.remove()
            self._result_nodes = []
            sc = self.server.scene
            import trimesh

            tm = trimesh.Trimesh(rv.mesh.vertices_m, facing_camera(rv.mesh), process=False,
                                 vertex_colors=np.concatenate([tinted_vertex_colors(rv),
                                                               np.full((rv.mesh.n_vertices, 1), 255, np.uint8)], 1))
            mesh_h = sc.add_mesh_trimesh("/world/result/mesh", tm)
            self._result_nodes.append(mesh_h)
            if self.operator:
                mesh_h.on_click(self._on_mesh_click)
            for i, loop in enumerate(rv.boundary_m):
                if len(loop) >= 3:
                    self._result_nodes.append(sc.add_spline_catmull_rom(
                        f"/world/result/boundary{i}", np.asarray(loop, float), closed=True, line_width=4.0,
                        color=BOUNDARY_COLOR))
            m = rv.measurements
            for name, axis, color, value in (("length", rv.length_axis_m, LENGTH_COLOR, m.length_mm),
                                             ("width", rv.width_axis_m, WIDTH_COLOR, m.width_mm)):
                if axis is None:
                    continue
                a = np.asarray(axis, np.float32).reshape(1, 2, 3)
                self._result_nodes.append(sc.add_line_segments(f"/world/result/{name}", a, colors=color,
                                                               line_width=4.0))
                text = f"{name.capitalize()} {value:.1f} mm" if value is not None else name.capitalize()
                self._result_nodes.append(sc.add_label(f"/world/result/{name}_label", text,
                                                       position=tuple(a[0, 1].tolist())))
            K = rv.intrinsics
            fov = 2 * math.atan2(K.height / 2, K.fy)
            for i, kf in enumerate(rv.keyframes):
                T = np.asarray(kf.T_reference_keyframe, float)
                img = resize_width(overlay_mask(kf.color, kf.mask), 160)
                self._result_nodes.append(sc.add_camera_frustum(
                    f"/world/result/kf{i}", fov=fov, aspect=K.width / K.height, scale=0.02, image=img,
                    format="jpeg", wxyz=tf.SO3.from_matrix(T[:3, :3]).wxyz, position=T[:3, 3],
                    color=(11, 110, 138), thickness=0.0008))
            showing_live = c.stage in ("live", "waiting", "capturing")
            for n in self._result_nodes:
                n.visible = not showing_live
            self._frame_wound(rv)
            self._draw_keyframe_images(rv)
            if self.operator:
                labels = tuple(f"{v.number} — {v.label}" for v in c.versions)
                self.version_dd.options = labels
                self.version_dd.value = labels[c.current]
                beds = tuple(f"bed {i + 1}" for i in range(max(1, rv.n_beds)))
                self.bed_dd.options = beds
                self.bed_dd.value = beds[min(rv.bed, len(beds) - 1)]
                self.head.value = int(round(math.degrees(rv.head_angle_rad))) % 360
            self._draw_stage("stage")

    def _frame_wound(self, rv: ResultView) -> None:
        """Bring every client's camera to the wound: on its line of sight from the reference camera, 25 cm off."""
        if not rv.boundary_m or len(rv.boundary_m[0]) < 3:
            return
        c = np.asarray(rv.boundary_m[0], float).mean(axis=0)
        dist = float(np.linalg.norm(c))
        if dist <= 0.05:
            return
        eye = c * max(0.0, (dist - 0.25) / dist)
        look, pos = tuple((R_WORLD_CAMERA @ c).tolist()), tuple((R_WORLD_CAMERA @ eye).tolist())
        self.server.initial_camera.look_at = look
        self.server.initial_camera.position = pos
        for client in self.server.get_clients().values():
            try:
                client.camera.position = pos
                client.camera.look_at = look
            except Exception:  # noqa: BLE001 — a client that just left
                log.debug("camera move failed", exc_info=True)

    def _draw_keyframe_images(self, rv: ResultView) -> None:
        for h in self.kf_images:
            h.remove()
        self.kf_images = []
        with self.kf_folder:
            for i, kf in enumerate(rv.keyframes):
                img = resize_width(overlay_mask(kf.color, kf.mask), 320)
                self.kf_images.append(self.server.gui.add_image(img, label=f"Keyframe {i + 1} (frame {kf.index})",
                                                                format="jpeg", jpeg_quality=80))

    # -- operator callbacks (never registered on the viewer's server) ----------------------------
    def _say(self, client: Any, reply: Reply) -> None:
        if client is None:
            return
        client.add_notification("Done" if reply.ok else "Not possible", reply.message, auto_close_seconds=6.0,
                                color="teal" if reply.ok else "orange")

    def _on_capture(self, event) -> None:
        self._say(event.client, self.c.start_capture(who=f"operator {event.client_id}"))

    def _on_finish(self, event) -> None:
        reply = self.c.finish_sweep(by=f"operator {event.client_id}")
        if not reply.ok:
            self._say(event.client, reply)

    def _on_live(self, event) -> None:
        self._say(event.client, self.c.go_live())

    def _on_version(self, event) -> None:
        try:
            number = int(str(self.version_dd.value).split(" ")[0])
        except ValueError:
            return
        if self.c.result is not None and number != self.c.result.number:
            self.c.select_version(number)

    def _on_tap_mode(self, event) -> None:
        self.tap_mode = {"Look": "off", "Add region": "add", "Remove region": "remove"}[event.target.value]
        word = {"off": "**look** (taps do nothing)", "add": "**add region** — tap missed wound bed",
                "remove": "**remove region** — tap a wrongly included area"}[self.tap_mode]
        self.tap_md.content = f"Tap mode: {word}."

    def _on_mesh_click(self, event) -> None:
        from .edits import ray_mesh_hit

        if self.tap_mode == "off" or self.c.result is None:
            return
        o = R_WORLD_CAMERA.T @ np.asarray(event.ray_origin, float)
        d = R_WORLD_CAMERA.T @ np.asarray(event.ray_direction, float)
        hit = ray_mesh_hit(self.c.result.view.mesh, o, d)
        if hit is None:
            self._say(event.client, Reply(False, "The tap missed the surface."))
            return
        self._say(event.client, self.c.correct_at_point(hit, self.tap_mode))

    def _on_bed(self, event) -> None:
        try:
            bed = int(str(self.bed_dd.value).split(" ")[1]) - 1
        except (IndexError, ValueError):
            return
        if self.c.result is not None and bed != self.c.result.view.bed:
            self._say(event.client, self.c.choose_bed(bed))

    def _on_head(self, event) -> None:
        self._say(event.client, self.c.turn_head(math.radians(float(self.head.value))))

    def _on_save(self, event) -> None:
        client = event.client
        try:
            patient = self.c.check_identifier("patient identifier", self.patient.value)
            wound = self.c.check_identifier("wound identifier", self.wound.value)
        except Exception as exc:  # noqa: BLE001 — InputError: show it
            self._say(client, Reply(False, str(exc)))
            return
        cur = self.c.result
        with client.gui.add_modal("Confirm saving") as modal:
            client.gui.add_markdown(f"Save **{len(self.c.versions)} version(s)** (shown: {cur.number} — "
                                    f"{cur.label}) for\n\n- patient **{patient}**\n- wound **{wound}**?")
            yes = client.gui.add_button("Yes, save", color="teal")
            no = client.gui.add_button("Cancel")

            @yes.on_click
            def _(_e) -> None:
                modal.close()
                reply = self.c.save(patient, wound)
                self._say(client, reply)
                if reply.ok:
                    self.saved_md.content = f"Saved: `{self.c.saved_dir}`"

            @no.on_click
            def _(_e) -> None:
                modal.close()

    def _refresh_sessions(self) -> None:
        rows = self.c.saved_sessions()
        self._sessions = {f"{r['patient_id']} / {r['wound_id']} — {r['saved_at']}": r["path"] for r in rows}
        opts = tuple(self._sessions) or ("—",)
        self.sessions_dd.options = opts
        self.sessions_dd.value = opts[0]

    def _on_reopen(self, event) -> None:
        path = getattr(self, "_sessions", {}).get(self.sessions_dd.value)
        if path is None:
            self._say(event.client, Reply(False, "No saved result to reopen."))
            return
        self._say(event.client, self.c.reopen_saved(path))

    def _on_viewer_link(self, event) -> None:
        if self.viewer_gate is None:
            self._say(event.client, Reply(False, "No viewer server is running."))
            return
        link = self.viewer_gate.issue_link()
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
        self.on_revoke_viewers()
        self._say(event.client, Reply(True, "Every viewer session and pending viewer link has ended."))


class LiveFeed:
    """Runs the source in a thread (frames → controller) and the overlay at its own slower rate."""

    def __init__(self, source: Any, controller: AppController) -> None:
        self.source = source
        self.c = controller
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._frames, name="woundview-feed", daemon=True),
                         threading.Thread(target=self._overlay, name="woundview-overlay", daemon=True)]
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
        except Exception as exc:  # noqa: BLE001 — keep the server up and say why on screen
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
                except Exception:  # noqa: BLE001
                    log.exception("overlay failed")
            self._stop.wait(max(0.05, period - (time.monotonic() - t0)))


__all__ = ["View", "LiveFeed", "measurement_html", "qr_image", "R_WORLD_CAMERA", "MEASUREMENT_KEYS"]
