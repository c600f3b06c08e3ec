"""The viser layer's result in the 3D view and the Result tab: the preliminary outline and numbers, the result's
mesh (coarse at once, the finer one after), outline, axes and keyframe frustums, the camera framed on the wound,
the Result tab opened; and the way back to it from a keyframe or two visits shown (:class:`ResultDrawing`, a part
of :class:`woundview.ui.app.View`)."""

from __future__ import annotations

import logging
import math
import threading
from types import SimpleNamespace
from typing import Any

import numpy as np

from .browser_mesh import fine_mesh, label_anchor, shown_mesh, trimesh_of
from .controller import ResultView
from .live import overlay_mask, resize_width
from .presentation import CAPTURING_HTML, NO_RESULT_HTML, measurement_html, preliminary_html, version_text
from .scene import BOUNDARY_COLOR, FRAME_FILL, LENGTH_COLOR, LIVE_CAMERA, R_WORLD_CAMERA, VIEW_FOV_RAD, WIDTH_COLOR

log = logging.getLogger(__name__)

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


class ResultDrawing:
    """The result drawn in the 3D view and on the Result tab (a part of :class:`~woundview.ui.app.View`)."""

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
                        "/world/result/boundary0",
                        pre.boundary_m,
                        closed=True,
                        thickness=4.0,
                        thickness_units="screen",
                        color=BOUNDARY_COLOR,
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
                            thickness=4.0,
                            thickness_units="screen",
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
                    sc.add_line_segments(
                        f"/world/result/{name}", a, colors=color, thickness=4.0, thickness_units="screen"
                    )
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
