"""The viser layer's corrections: the tap modes, a tap on the surface or on a keyframe's image shown in the 3D
view (whole or zoomed in), the previewed outline and Apply, Discard, Undo, the wound bed and the head direction
(:class:`TapControls`, a part of :class:`woundview.ui.app.View`; every decision is the controller's)."""

from __future__ import annotations

import logging
import math

import numpy as np

from .controller import Reply
from .live import overlay_mask, resize_width
from .presentation import tap_mode_text
from .scene import R_WORLD_CAMERA

log = logging.getLogger(__name__)


class TapControls:
    """Taps and corrections on the operator's Result tab (a part of :class:`~woundview.ui.app.View`)."""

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
                            thickness=5.0,
                            thickness_units="screen",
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
