"""The controller's corrections: a tapped region previewed, then applied as the next version, undone; the wound
bed and the head direction chosen; another version shown (:class:`Corrections`, a part of
:class:`woundview.ui.controller.AppController`, tested through it)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import WoundviewError
from .edits import CONFIRM_AREA_CHANGE, EditMode, edited_verdict, grow_region, project_to_keyframes
from .state import PendingCorrection, Reply


class Corrections:
    """The corrections of the shown result (a part of :class:`~woundview.ui.controller.AppController`)."""

    # -- corrections ------------------------------------------------------------------------------
    # A correction is made in two steps: a *preview* (the tapped region grown to the wound's edge, re-measured,
    # not yet a version: ``pending``) and ``apply_correction`` (it becomes the next version); one that changes
    # the area by more than CONFIRM_AREA_CHANGE asks for a second, confirming Apply.  ``undo_correction`` takes
    # the last one back in one tap.  Every correction needs a signed-in operator (with a records store), and the
    # verdict of an edited outline names them and is never better than the one it was made on (edits.edited_verdict).
    # ``correct_at_point`` / ``correct_at_pixel`` / ``choose_bed`` / ``turn_head`` preview and apply in one call
    # (a confirmation still asked for where the area changes a lot).
    def _refuse_correction(self, why: str) -> Reply:
        """A correction not applied: the shown version stays, and the reason stays on screen beside it."""
        cur = self.result
        kept = f" Version {cur.number} stays shown." if cur is not None else ""
        self.correction_note = f"Correction not applied: {why}.{kept}"
        self._emit("notice")
        return Reply(False, self.correction_note)

    def _operator(self, actor: Any) -> str | None:
        """Who corrects: the signed-in operator's name; None when a records store needs a sign-in first."""
        if self.records is None:
            return getattr(actor, "username", None) or "the operator"
        from .records import WRITE_ROLES

        if actor is None or getattr(actor, "role", None) not in WRITE_ROLES:
            return None
        return actor.username

    def _prepare(self, label: str, actor: Any, regions: dict[int, np.ndarray] | None = None, **changes) -> Reply:
        """Re-measure the shown version with ``changes`` into ``pending`` (nothing is a version yet)."""
        who = self._operator(actor)
        if who is None:
            return Reply(False, "Sign in to correct the outline (corrections are saved under your name).")
        masks = changes.get("masks")
        with self._lock:
            cur = self.result
            if cur is None or self.stage != "result":
                return Reply(False, "There is no result to correct yet.")
            if self.remeasure_fn is None:
                return Reply(False, "Corrections are not available with this pipeline.")
            if masks is not None:
                after = {**self.current_masks(), **masks}
                if not any(np.asarray(m).any() for m in after.values()):
                    return self._refuse_correction(
                        "it would remove the whole wound (no wound left in any "
                        "keyframe); tap only the part that is not wound"
                    )
            self.pending = None
            self.stage = "processing"
            self.progress = ("re-measuring", 0.0)
        self._emit("stage")
        t0 = self._clock()
        try:
            result = self.remeasure_fn(cur.result, **changes)
            m = getattr(result, "measurements", None)
            if m is not None and masks is not None:
                edited_verdict(m.quality, cur.view.measurements.quality, who)
            view = self.view_fn(result)
        except WoundviewError as exc:
            with self._lock:
                self.stage = "result"
            self._emit("stage")
            return self._refuse_correction(str(exc))
        m = view.measurements
        if m.quality.status == "rejected" and not (m.area_mm2 or 0) > 0:
            # nothing would be left to measure: keep the version shown (its mesh stays in the 3D view)
            with self._lock:
                self.stage = "result"
            self._emit("stage")
            return self._refuse_correction(
                "the result would be rejected (" + ("; ".join(m.quality.reasons) or "nothing left to measure") + ")"
            )
        a0, a1 = cur.view.measurements.area_mm2, m.area_mm2
        change = None if not a0 or a1 is None else (a1 - a0) / a0
        with self._lock:
            self.pending = PendingCorrection(
                label,
                result,
                view,
                self._clock() - t0,
                cur.number,
                {**self.current_masks(), **masks} if masks is not None else None,
                dict(regions or {}),
                a0,
                a1,
                change,
                change is not None and abs(change) > CONFIRM_AREA_CHANGE,
                who,
            )
            self.stage = "result"
            self.correction_note = ""
        self._emit("stage")
        self._emit("preview")
        return Reply(True, self.preview_text())

    def preview_text(self) -> str:
        """What the pending correction would change, in words (empty without one)."""
        p = self.pending
        if p is None:
            return ""
        if p.area_before_mm2 is not None and p.area_after_mm2 is not None:
            pct = "" if p.area_change is None else f" ({100 * p.area_change:+.0f} %)"
            what = f"area {p.area_before_mm2 / 100:.2f} → {p.area_after_mm2 / 100:.2f} cm²{pct}"
        else:
            what = "the numbers change"
        ask = (
            ""
            if not p.needs_confirmation
            else (
                " It changes the area by more than 25 %: press Apply again to confirm."
                if p.armed
                else " It changes the area by more than 25 %: Apply asks you to confirm."
            )
        )
        return f"Preview — {p.label}: {what}. Apply to make it version {len(self.versions) + 1}, or Discard.{ask}"

    def apply_correction(self, actor: Any = None, *, confirm: bool = False) -> Reply:
        """The pending correction becomes the next version (shown).  A large area change needs ``confirm`` or a
        second Apply."""
        if self._operator(actor) is None:
            return Reply(False, "Sign in to correct the outline (corrections are saved under your name).")
        with self._lock:
            p = self.pending
            if p is None:
                return Reply(False, "There is no correction to apply: tap the wound first.")
            if self.stage != "result" or self.result is None or self.result.number != p.parent:
                self.pending = None
                return Reply(False, "The shown version changed since the preview: tap again.")
            ask = p.needs_confirmation and not (confirm or p.armed)
            if ask:
                p.armed = True
            else:
                v = self._add_version(p.label, p.result, p.view, p.seconds, p.masks)
                self.pending = None
                self.saved_dir = None
        if ask:
            self._emit("preview")
            return Reply(False, self.preview_text())
        self._emit("result")
        return Reply(True, f"Version {v.number}: {v.label}.")

    def discard_correction(self) -> Reply:
        with self._lock:
            if self.pending is None:
                return Reply(False, "There is no correction to discard.")
            self.pending = None
        self._emit("preview")
        return Reply(True, "Correction discarded.")

    def undo_correction(self, actor: Any = None) -> Reply:
        """One tap back: a pending preview is discarded; else the newest correction (not yet saved) is taken
        back and the version it was made on is shown; a saved one stays in the visit, its parent is shown."""
        if self.pending is not None:
            return self.discard_correction()
        if self._operator(actor) is None:
            return Reply(False, "Sign in to correct the outline (corrections are saved under your name).")
        with self._lock:
            if self.busy:
                return Reply(False, "A capture is running.")
            if len(self.versions) < 2 or self.result is None:
                return Reply(False, "There is no correction to undo.")
            last = self.versions[-1]
            parent = last.parent or len(self.versions) - 1
            if len(self.versions) > self.stored_versions:  # not saved yet: it is dropped
                self.versions.pop()
                what = f"Version {last.number} ({last.label}) undone"
            else:
                what = (
                    f"Version {last.number} stays saved in the visit (Save again to make the shown one the "
                    f"visit's current version)"
                )
            self.current = max(0, min(parent, len(self.versions)) - 1)
            self.correction_note = ""
        self._emit("result")
        return Reply(True, f"{what}; version {self.result.number} is shown.")

    def current_masks(self) -> dict[int, np.ndarray]:
        cur = self.result
        if cur is None:
            return {}
        return {k.index: k.mask for k in cur.view.keyframes if k.mask is not None}

    def _edit_keyframes(self, taps: list[tuple[int, int, int]], mode: EditMode) -> tuple[dict, dict, list[str]]:
        """``taps``: (position in the keyframe list, u, v) → (edited masks, regions, reasons nothing changed)."""
        cur = self.result
        kfs = cur.view.keyframes
        masks, regions, why = {}, {}, []
        for k, u, v in taps:
            kf = kfs[k]
            old = kf.mask if kf.mask is not None else np.zeros(kf.color.shape[:2], bool)
            e = grow_region(np.asarray(old, bool), kf.color, u, v, mode, depth_m=kf.depth_m)
            if e.changed:
                masks[kf.index], regions[kf.index] = e.mask, e.region
            elif e.reason:
                why.append(e.reason)
        return masks, regions, why

    def preview_at_point(self, point_ref: np.ndarray, mode: EditMode, actor: Any = None) -> Reply:
        """A tap on the mesh at ``point_ref`` (reference camera frame): the region grown in every keyframe that
        sees it, previewed."""
        cur = self.result
        if cur is None:
            return Reply(False, "There is no result to correct yet.")
        if self._operator(actor) is None:
            return Reply(False, "Sign in to correct the outline (corrections are saved under your name).")
        kfs = cur.view.keyframes
        hits = project_to_keyframes(
            point_ref, [k.T_reference_keyframe for k in kfs], cur.view.intrinsics, [k.depth_m for k in kfs]
        )
        if not hits:
            return Reply(False, "That point is not seen in any keyframe; tap closer to the wound.")
        masks, regions, why = self._edit_keyframes([(h.keyframe, h.u, h.v) for h in hits], mode)
        if not masks:
            return self._refuse_correction(why[0] if why else "nothing changes there")
        verb = "added" if mode == "add" else "removed"
        return self._prepare(f"{verb} a region ({len(masks)} keyframes)", actor, regions, masks=masks)

    def preview_at_pixel(self, keyframe: int, u: int, v: int, mode: EditMode, actor: Any = None) -> Reply:
        """A tap on keyframe image ``keyframe`` (position in the result's list) at pixel (u, v), previewed."""
        cur = self.result
        if cur is None:
            return Reply(False, "There is no result to correct yet.")
        if not 0 <= keyframe < len(cur.view.keyframes):
            return Reply(False, f"No keyframe {keyframe + 1}.")
        if self._operator(actor) is None:
            return Reply(False, "Sign in to correct the outline (corrections are saved under your name).")
        masks, regions, why = self._edit_keyframes([(keyframe, u, v)], mode)
        if not masks:
            return self._refuse_correction(why[0] if why else "nothing changes there")
        verb = "added" if mode == "add" else "removed"
        return self._prepare(f"{verb} a region on image {keyframe + 1}", actor, regions, masks=masks)

    def _then_apply(self, reply: Reply, actor: Any, confirm: bool) -> Reply:
        if not reply.ok or self.pending is None:
            return reply
        return self.apply_correction(actor, confirm=confirm)

    def correct_at_point(
        self, point_ref: np.ndarray, mode: EditMode, actor: Any = None, *, confirm: bool = False
    ) -> Reply:
        """Preview and apply in one call (a large area change still needs ``confirm``)."""
        return self._then_apply(self.preview_at_point(point_ref, mode, actor), actor, confirm)

    def correct_at_pixel(
        self, keyframe: int, u: int, v: int, mode: EditMode, actor: Any = None, *, confirm: bool = False
    ) -> Reply:
        """Preview and apply in one call (a large area change still needs ``confirm``)."""
        return self._then_apply(self.preview_at_pixel(keyframe, u, v, mode, actor), actor, confirm)

    def choose_bed(self, bed: int, actor: Any = None, *, confirm: bool = False) -> Reply:
        cur = self.result
        if cur is None:
            return Reply(False, "There is no result yet.")
        if not 0 <= bed < cur.view.n_beds:
            return Reply(False, f"There are {cur.view.n_beds} wound beds; no bed {bed + 1}.")
        if bed == cur.view.bed:
            return Reply(False, f"Bed {bed + 1} is already measured.")
        return self._then_apply(self._prepare(f"bed {bed + 1}", actor, bed=bed), actor, confirm)

    def turn_head(self, angle_rad: float, actor: Any = None, *, confirm: bool = False) -> Reply:
        """Set the head-to-toe direction: ``angle_rad`` clockwise from image-up in the reference view."""
        cur = self.result
        if cur is None:
            return Reply(False, "There is no result yet.")
        a = float(np.mod(angle_rad, 2 * np.pi))
        if abs(a - cur.view.head_angle_rad) < 1e-6:
            return Reply(False, "The head direction is already set so.")
        return self._then_apply(
            self._prepare(f"head direction {np.degrees(a):.0f}°", actor, head_angle_rad=a), actor, confirm
        )

    def select_version(self, number: int) -> Reply:
        with self._lock:
            if not 1 <= number <= len(self.versions):
                return Reply(False, f"No version {number}.")
            self.current = number - 1
            self.correction_note = ""
            self.pending = None
        self._emit("result")
        return Reply(True, f"Showing version {number}.")
