"""The app's state and actions, without viser: what the operator can do and what every screen shows.

The viser layer (:mod:`woundview.ui.app`) only draws this state and forwards
presses and taps here; tests drive the controller directly.  Like nerfview's
``Viewer(server, render_fn)``, the controller is handed the computation:

* ``measure(capture, *, masks=None, progress=None) -> result`` — the same
  ``run_measure`` with the same config as ``woundview measure``;
* ``remeasure(result, *, masks=None, bed=None, head_angle_rad=None) -> result``
  — transfer + measurement only, for corrections;
* ``segment(rgb) -> mask`` for the live overlay (optional);
* ``view(result) -> ResultView`` — what of a result is drawn.

One capture at a time, for every client: actions take a lock and answer a
:class:`Reply` (refusals are polite sentences, never exceptions).
"""

from __future__ import annotations

import datetime
import inspect
import json
import logging
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..errors import InputError, WoundviewError
from ..records.identifiers import check_identifier, identifier_problem
from ..types import CameraIntrinsics, Capture, Measurements, Mesh, RGBDFrame
from .edits import CONFIRM_AREA_CHANGE, EditMode, edited_verdict, grow_region, project_to_keyframes
from .live import Hints, LiveConfig, capture_hints, decimate_cloud, overlay_mask, resize_width

log = logging.getLogger(__name__)

Stage = Literal["live", "waiting", "capturing", "processing", "result", "failed"]
Event = Literal[
    "stage", "progress", "hints", "cloud", "image", "result", "sessions", "notice", "preview", "preliminary"
]


@dataclass
class Reply:
    ok: bool
    message: str


@dataclass
class KeyframeImage:
    """One keyframe's image as the UI shows it (its colour, mask and pose; the measurement's own keyframe, with
    its depth for transferring labels, is :class:`woundview.transfer.KeyframeView`)."""

    index: int  # frame index in the capture
    color: np.ndarray  # RGB uint8
    depth_m: np.ndarray | None
    mask: np.ndarray | None
    T_reference_keyframe: np.ndarray


@dataclass
class ResultView:
    """What is drawn of one result, in the reference camera frame (metres)."""

    measurements: Measurements
    mesh: Mesh
    face_labels: np.ndarray | None  # bool per face: wound bed
    boundary_m: list[np.ndarray]  # closed polylines (N, 3)
    length_axis_m: np.ndarray | None  # (2, 3) end points
    width_axis_m: np.ndarray | None
    keyframes: list[KeyframeImage]
    intrinsics: CameraIntrinsics
    n_beds: int = 1
    bed: int = 0
    head_angle_rad: float = 0.0


@dataclass
class ResultVersion:
    number: int
    label: str
    result: Any
    view: ResultView
    created: str
    processing_s: float | None  # None: reopened from the records store, which keeps no processing time
    masks: dict[int, np.ndarray] | None = None
    parent: int | None = None  # the version a correction was made on
    #: its number in the records store once saved (the same as ``number`` for visits saved since schema 3; a
    #: visit saved before keeps the store's own order, the app shows the app's)
    store_version: int | None = None


@dataclass
class PendingCorrection:
    """A correction previewed, not yet a version (``AppController.pending``)."""

    label: str
    result: Any
    view: ResultView
    seconds: float
    parent: int  # the number of the version it was made on
    masks: dict[int, np.ndarray] | None  # every keyframe's mask after the edit (None: not a mask edit)
    regions: dict[int, np.ndarray]  # frame index → the pixels added or removed (to draw the preview)
    area_before_mm2: float | None
    area_after_mm2: float | None
    area_change: float | None  # (after − before) / before
    needs_confirmation: bool
    operator: str
    armed: bool = False  # the first Apply of a large change was pressed: the next one applies it


def app_order(rows: list) -> list[int]:
    """The indices of a stored visit's versions (``rows[i][0]`` each, in the store's order) in the app's
    numbering: those the app saved by their ``app_version`` (when these are 1 to k, each once), then any
    other (a correction made in the records store afterwards) in the store's order; else the store's order.

    The app saves the shown version last (the visit's current), so the store's order differs from the
    app's whenever a version other than the newest was shown; reopened, each version keeps its number."""
    nums = [r[0].get("app_version") for r in rows]
    app = [i for i, n in enumerate(nums) if isinstance(n, int) and not isinstance(n, bool)]
    if sorted(nums[i] for i in app) != list(range(1, len(app) + 1)):
        return list(range(len(rows)))
    return sorted(app, key=lambda i: nums[i]) + [i for i in range(len(rows)) if i not in app]


@dataclass(frozen=True)
class CaptureConfig:
    #: frames in a guided sweep before it ends by itself (a replay source ends at its own last frame)
    max_frames: int = 120


def quantize_like_folder(frame: RGBDFrame, position: int, depth_scale: float) -> RGBDFrame:
    """The frame exactly as a capture folder written and read back would hold it.

    ``write_capture_folder`` stores depth as ``round(depth × scale)`` in uint16 and
    ``FolderSource`` divides by ``float32(scale)``; measuring the quantised frames
    here makes the app's numbers identical to ``woundview measure`` on the saved folder.
    """
    units = np.clip(np.round(frame.depth_m.astype(np.float64) * depth_scale), 0, 65535).astype(np.uint16)
    return RGBDFrame(
        frame.color.copy(),
        units.astype(np.float32) / np.float32(depth_scale),
        index=position,
        timestamp_s=position / 30.0,
        name=f"{position:06d}",
    )


def _private_dir(path: Path) -> None:
    """``path`` made (if need be) with the records store's folder mode: it holds wound photos."""
    from ..records import perms

    try:
        path.mkdir(parents=True, exist_ok=True)
        perms.apply_to_new(path, is_dir=True)
    except OSError as exc:
        log.warning("%s: %s", path, exc)


@dataclass(frozen=True)
class Preliminary:
    """A sweep's numbers before their 1σ and verdicts: ``values`` in the units of their keys (``area_mm2``,
    ``perimeter_mm``, …, None where not measured), the outline in the reference camera frame (metres), and
    when they came (seconds after the sweep's end)."""

    values: dict[str, float | None]
    boundary_m: np.ndarray
    after_sweep_s: float


def _accepts(fn: Callable[..., Any], name: str) -> bool:
    """Whether ``fn`` takes the keyword ``name`` (a stand-in pipeline may not: it gets no early results)."""
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False
    return name in params  # named: a **kwargs wrapper may forward it to a function that takes none


class AppController:
    def __init__(
        self,
        *,
        measure: Callable[..., Any],
        view: Callable[[Any], ResultView],
        remeasure: Callable[..., Any] | None = None,
        load: Callable[[Path], Any] | None = None,
        segment: Callable[[np.ndarray], np.ndarray] | None = None,
        data_dir: Path,
        intrinsics: CameraIntrinsics,
        replay: bool,
        source_label: str = "",
        device: dict[str, str] | None = None,
        live: LiveConfig = LiveConfig(),  # noqa: B008 — frozen
        capture: CaptureConfig = CaptureConfig(),
        sweep_length: int | None = None,
        about: dict[str, str] | None = None,
        background: Callable[[Callable[[], None]], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        records: Any | None = None,
    ) -> None:
        self.measure_fn = measure
        self.view_fn = view
        self.remeasure_fn = remeasure
        self.load_fn = load
        self.segment_fn = segment
        self.data_dir = Path(data_dir)
        self.intrinsics = intrinsics
        self.replay = replay
        self.source_label = source_label
        self.device = dict(device or {})
        self.live_config = live
        self.capture_config = capture
        #: frames in one pass of a replayed sweep whose indices keep counting when it loops (phantom)
        self.sweep_length = sweep_length
        self.about = dict(about or {})
        #: the records store (:class:`woundview.ui.records.AppRecords`); None: session folders under data_dir
        self.records = records
        self.saved_visit: int | None = None
        #: how many of ``versions`` the store holds (in ``saved_visit``): a later Save adds only the rest
        self.stored_versions = 0
        self.wound_id: int | None = None
        self._background = background or (lambda fn: threading.Thread(target=fn, daemon=True).start())
        self._clock = clock
        self._lock = threading.RLock()
        self._listeners: list[Callable[[Event], None]] = []

        self.stage: Stage = "live"
        self.progress: tuple[str, float] = ("", 0.0)
        self.capture_owner = ""
        self.message = "Point the camera at the wound, then press Capture."
        self.frames: list[RGBDFrame] = []
        self._last_index = -1
        self.sweep_end_s: float | None = None
        self.sweep_to_result_s: float | None = None
        #: the sweep's numbers before their 1σ and verdicts (the pipeline's "outline" partial result), shown as
        #: preliminary while the rest is computed; None outside a run and once the result (or a failure) is in
        self.preliminary: Preliminary | None = None
        self.sweep_to_preliminary_s: float | None = None
        self.versions: list[ResultVersion] = []
        self.current = -1  # index into versions
        #: why the last correction was not applied (shown beside the version until the next version or pick)
        self.correction_note = ""
        #: a correction previewed, not yet a version
        self.pending: PendingCorrection | None = None
        self.capture: Capture | None = None
        self.capture_dir: Path | None = None
        self.saved_dir: Path | None = None
        self.session_ids: tuple[str, str] | None = None

        self.latest_frame: RGBDFrame | None = None
        self.cloud: tuple[np.ndarray, np.ndarray] | None = None
        self.cloud_updates = 0
        self.image: np.ndarray | None = None
        self.live_mask: np.ndarray | None = None
        self.hints: Hints | None = None
        self._last_cloud_s = -1e9

    # -- events -----------------------------------------------------------------------------------
    def subscribe(self, fn: Callable[[Event], None]) -> None:
        self._listeners.append(fn)

    def _emit(self, event: Event) -> None:
        for fn in list(self._listeners):
            try:
                fn(event)
            except Exception:
                log.exception("a view failed on event %s", event)

    # -- live -------------------------------------------------------------------------------------
    def on_frame(self, frame: RGBDFrame) -> None:
        """Called for every frame of the live source (its own thread)."""
        self.latest_frame = frame
        now = self._clock()
        streaming = self.stage in ("live", "waiting", "capturing")  # no live cloud while a result is shown
        if streaming and now - self._last_cloud_s >= 0.9 / self.live_config.cloud_hz:  # 10 % slack for jitter
            self._last_cloud_s = now
            self.cloud = decimate_cloud(
                frame.depth_m,
                frame.color,
                self.intrinsics,
                self.live_config.point_budget,
                max_depth_m=self.live_config.max_depth_m,
            )
            self.cloud_updates += 1
            self._emit("cloud")
        finish = False
        with self._lock:
            n = self.sweep_length
            sweep_start = frame.index % n == 0 if n else (frame.index == 0 or frame.index < self._last_index)
            if self.stage == "waiting" and sweep_start:
                self.stage = "capturing"
                self.message = "Sweep in an arc around the wound, keeping it in view."
                self._emit("stage")
            if self.stage == "capturing":
                if self.replay and self.frames and (sweep_start or frame.index <= self._last_index):
                    finish = True  # the replayed sweep has come round to its start: it is complete
                else:
                    self.frames.append(frame)
                    self.progress = (f"{len(self.frames)} frames", min(1.0, len(self.frames) / self._target()))
                    self._emit("progress")
                    if len(self.frames) >= self._target():
                        finish = True
            self._last_index = frame.index
        if finish:
            self.finish_sweep(by="the sweep's end")

    def _target(self) -> int:
        return self.capture_config.max_frames

    def refresh_overlay(self) -> None:
        """Segment the latest frame and recompute the hints (the image's own, slower rate)."""
        frame = self.latest_frame
        if frame is None:
            return
        mask = None
        if self.segment_fn is not None:
            try:
                mask = self.segment_fn(frame.color)
            except WoundviewError as exc:
                log.warning("live segmentation failed: %s", exc)
        self.live_mask = mask
        self.hints = capture_hints(frame.depth_m, frame.color, mask)
        self.image = resize_width(overlay_mask(frame.color, mask), self.live_config.image_width)
        self._emit("image")
        self._emit("hints")

    def source_failed(self, why: str) -> None:
        """The camera stopped: abort a running sweep (never measured as if complete)."""
        with self._lock:
            if self.stage in ("waiting", "capturing"):
                self.frames = []
                self.stage = "failed"
            self.message = f"The camera stopped: {why}. Reconnect it and restart the server."
        self._emit("stage")

    def go_live(self) -> Reply:
        with self._lock:
            if self.busy:
                return Reply(False, "A capture is running.")
            self.stage = "live"
            self.message = "Point the camera at the wound, then press Capture."
        self._emit("stage")
        return Reply(True, "Live view.")

    # -- capture ----------------------------------------------------------------------------------
    @property
    def busy(self) -> bool:
        return self.stage in ("waiting", "capturing", "processing")

    def start_capture(self, who: str = "operator") -> Reply:
        with self._lock:
            if self.busy:
                what = "being processed" if self.stage == "processing" else "in progress"
                return Reply(
                    False,
                    f"A capture is already {what} (started by {self.capture_owner}). "
                    "One capture at a time — please wait for it to finish.",
                )
            self.frames = []
            self.capture_owner = who
            self.stage = "waiting" if self.replay else "capturing"
            self.progress = ("starting", 0.0)
            self.message = (
                "Hold the camera still at the start of the sweep."
                if self.replay
                else "Sweep in an arc around the wound, keeping it in view."
            )
            self.saved_dir = None
        log.info("capture started by %s", who)
        self._emit("stage")
        return Reply(True, "Capture started.")

    def finish_sweep(self, by: str = "operator") -> Reply:
        with self._lock:
            if self.stage not in ("capturing", "waiting"):
                return Reply(False, "No sweep is running.")
            if len(self.frames) < 2:
                self.stage = "failed"
                self.message = "The sweep was too short — press Capture and sweep again."
                self._emit("stage")
                return Reply(False, self.message)
            self.sweep_end_s = self._clock()
            frames = [quantize_like_folder(f, i, 1000.0) for i, f in enumerate(self.frames)]
            self.frames = []
            self.capture = Capture(
                frames, self.intrinsics, source_kind="folder", depth_scale=1000.0, device=self.device
            )
            self.stage = "processing"
            self.progress = ("measuring", 0.0)
            self.message = "Measuring…"
        log.info("sweep ended by %s with %d frames", by, len(frames))
        self._emit("stage")
        self._background(self._run_measure)
        return Reply(True, f"Sweep finished: {len(frames)} frames.")

    def _progress(self, message: str, fraction: float) -> None:
        self.progress = (message, float(fraction))
        self._emit("progress")

    def _run_measure(self) -> None:
        capture = self.capture
        assert capture is not None
        t0 = self._clock()
        with self._lock:
            self.preliminary, self.sweep_to_preliminary_s = None, None
        extra = {"partial": self._partial} if _accepts(self.measure_fn, "partial") else {}
        try:
            result = self.measure_fn(capture, progress=self._progress, **extra)
            view = self.view_fn(result)
        except WoundviewError as exc:
            with self._lock:
                self.preliminary = None
                self.stage = "failed"
                self.message = f"Could not measure: {exc}"
            self._emit("stage")
            return
        except Exception as exc:
            log.exception("measurement failed")
            with self._lock:
                self.preliminary = None
                self.stage = "failed"
                self.message = f"Internal error while measuring ({type(exc).__name__}); see the server log."
            self._emit("stage")
            return
        with self._lock:
            self.versions = []
            self.pending = None
            self.saved_visit, self.stored_versions = None, 0  # a new sweep is a new visit
            self._add_version("automatic", result, view, self._clock() - t0, None)
            self.preliminary = None
            self.sweep_to_result_s = self._clock() - (self.sweep_end_s or t0)
            self.stage = "result"
            self.message = "Result ready. Check the outline; tap to correct it if needed."
        self._emit("stage")
        self._emit("result")
        self._background(self._write_capture)

    def _partial(self, kind: str, payload: dict) -> None:
        """The pipeline's early results (``run_measure(partial=...)``): the outline and its numbers are shown at
        once as preliminary (issue 14: a nurse waits for the area, not for its 1σ and the quality checks)."""
        if kind != "outline":
            return
        values = {
            k: (None if v is None or not np.isfinite(v) else float(v))
            for k, v in dict(payload.get("values") or {}).items()
        }
        boundary = np.asarray(payload.get("boundary_m", np.zeros((0, 3))), float).reshape(-1, 3)
        with self._lock:
            if self.stage != "processing":
                return
            self.sweep_to_preliminary_s = self._clock() - (self.sweep_end_s or self._clock())
            self.preliminary = Preliminary(values, boundary, self.sweep_to_preliminary_s)
            self.message = "Outline and numbers ready; checking their uncertainty and quality…"
        log.info("preliminary numbers %.2f s after the sweep's end", self.sweep_to_preliminary_s)
        self._emit("preliminary")

    def _write_capture(self) -> None:
        from ..sources.folder import write_capture_folder

        work = self.data_dir / "work" / datetime.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
        _private_dir(self.data_dir / "work")
        try:  # written under a temporary name, so a complete folder is all anyone ever sees
            write_capture_folder(self.capture, work / "capture.tmp", masks=False)
            (work / "capture.tmp").rename(work / "capture")
            self.capture_dir = work / "capture"
            log.info("capture written to %s", self.capture_dir)
        except OSError as exc:
            log.error("could not write the capture to %s: %s", work, exc)

    def _add_version(
        self, label: str, result: Any, view: ResultView, seconds: float, masks: dict[int, np.ndarray] | None
    ) -> ResultVersion:
        parent = self.result.number if self.result is not None and self.versions else None
        v = ResultVersion(
            len(self.versions) + 1,
            label,
            result,
            view,
            datetime.datetime.now().isoformat(timespec="seconds"),
            seconds,
            masks,
            parent,
        )
        self.versions.append(v)
        self.current = len(self.versions) - 1
        self.correction_note = ""
        return v

    @property
    def result(self) -> ResultVersion | None:
        return self.versions[self.current] if 0 <= self.current < len(self.versions) else None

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

    # -- sessions ---------------------------------------------------------------------------------
    @staticmethod
    def check_identifier(what: str, value: str) -> str:
        """The identifier rule of the store (:mod:`woundview.records.identifiers`): one rule everywhere."""
        return check_identifier(what, value)

    @staticmethod
    def identifier_hint(value: str) -> str:
        """The inline hint under an identifier field as it is typed: "" when ``value`` will be accepted."""
        problem = identifier_problem(value)
        return "" if problem is None or not (value or "").strip() else problem

    def save(self, patient_id: str, wound_id: str, actor: Any = None) -> Reply:
        """Save every version of the current result (the caller has confirmed): into the records store as one
        visit, or without a store as a session folder."""
        try:
            patient = self.check_identifier("patient identifier", patient_id)
            wound = self.check_identifier("wound identifier", wound_id)
        except InputError as exc:
            return Reply(False, str(exc))
        with self._lock:
            if not self.versions or self.stage != "result":
                return Reply(False, "There is no finished result to save.")
            versions = list(self.versions)
            current = self.current
        if self.records is not None:
            if actor is None:
                return Reply(False, "Sign in (Session tab) before saving.")
            # saved before (or reopened) under the same identifiers: the same visit, only what is new is added
            again = self.saved_visit is not None and self.session_ids == (patient, wound)
            stored = self.stored_versions if again else 0
            try:
                wid, visit = self.records.save(
                    versions,
                    current,
                    patient,
                    wound,
                    self.capture,
                    actor,
                    device=self.device,
                    source=self.source_label,
                    visit_id=self.saved_visit if again else None,
                    stored=stored,
                )
            except (OSError, WoundviewError) as exc:
                log.exception("save into the records store failed")
                return Reply(False, f"Could not save: {exc}")
            self.saved_visit, self.wound_id = visit, wid
            self.stored_versions = len(versions)
            self.saved_dir = Path(f"visit {visit}")
            self.session_ids = (patient, wound)
            log.info("saved visit %d of wound %d", visit, wid)
            self._emit("sessions")
            shown = versions[current]
            what = (
                f"Saved {len(versions) - stored} new version(s)"
                if stored and len(versions) > stored
                else "Saved"
                if not stored
                else "Saved the shown version as the current one"
            )
            return Reply(
                True,
                f"{what} for patient {patient}, wound {wound} (visit {visit}); current: version "
                f"{shown.number} — {shown.label}.",
            )
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
        final = self.data_dir / "sessions" / patient / wound / stamp
        tmp = final.with_name(final.name + ".tmp")
        try:
            if tmp.exists():
                shutil.rmtree(tmp)
            tmp.mkdir(parents=True)
            rows = []
            for v in versions:
                folder = f"v{v.number}"
                v.result.write(tmp / folder)
                rows.append(
                    {
                        "version": v.number,
                        "label": v.label,
                        "created": v.created,
                        "processing_s": None if v.processing_s is None else round(v.processing_s, 3),
                        "folder": folder,
                    }
                )
            if self.capture is not None:
                from ..sources.folder import write_capture_folder

                write_capture_folder(self.capture, tmp / "capture", masks=False)
            meta = {
                "schema": "woundview/session/1",
                "patient_id": patient,
                "wound_id": wound,
                "saved_at": datetime.datetime.now().isoformat(timespec="seconds"),
                "source": self.source_label,
                "shown_version": current + 1,
                "versions": rows,
                "software": self.about.get("version", ""),
            }
            from ..io import write_json

            write_json(tmp / "session.json", meta)
            tmp.rename(final)
        except (OSError, WoundviewError) as exc:
            return Reply(False, f"Could not save: {exc}")
        self.saved_dir = final
        self.session_ids = (patient, wound)
        log.info("session saved to %s", final)
        self._emit("sessions")
        return Reply(True, f"Saved {len(versions)} version(s) for patient {patient}, wound {wound}.")

    def saved_sessions(self) -> list[dict]:
        """Earlier results, newest first: ``{"label", "key", …}`` (key: a visit id, or a session folder)."""
        if self.records is not None:
            try:
                return [{"label": r.label, "key": r.visit_id, "wound_id": r.wound_id} for r in self.records.visits()]
            except WoundviewError as exc:
                log.error("could not list the stored visits: %s", exc)
                return []
        root = self.data_dir / "sessions"
        out = []
        if not root.is_dir():
            return out
        for f in sorted(root.glob("*/*/*/session.json"), reverse=True):
            try:
                meta = json.loads(f.read_text())
            except (OSError, json.JSONDecodeError):
                continue
            meta["path"] = meta["key"] = str(f.parent)
            meta["label"] = f"{meta.get('patient_id')} / {meta.get('wound_id')} — {meta.get('saved_at')}"
            out.append(meta)
        return out

    def reopen_saved(self, key: str | Path | int) -> Reply:
        if self.load_fn is None:
            return Reply(False, "Reopening is not available with this pipeline.")
        if self.records is not None and isinstance(key, int):
            return self.reopen_visit(key, self.load_fn)
        return self.reopen(key, self.load_fn)

    def reopen_visit(self, visit_id: int, loader: Callable[[Path], Any]) -> Reply:
        """Show a stored visit's versions again (copied out of the store, each file checked)."""
        work = self.data_dir / "work" / f"visit-{visit_id}"
        _private_dir(self.data_dir / "work")
        try:
            rows = self.records.version_folders(visit_id, work)
            if not rows:
                return Reply(False, f"Visit {visit_id} holds no measurement.")
            loaded = []
            for row, folder in rows:
                res = loader(folder)
                loaded.append((row, self.records.app_label(row), res, self.view_fn(res)))
            cur_row = self.records.store.current_measurement(visit_id)
            current_id = None if cur_row is None else cur_row["id"]
            wid = self.records.wound_of_visit(visit_id)
            visit = self.records.store.visit(visit_id)
            w = self.records.store.wound(wid)
            patient = self.records.store.patient(w["patient_id"])["pseudonym"]
        except (OSError, KeyError, WoundviewError) as exc:
            return Reply(False, f"Could not reopen visit {visit_id}: {exc}")
        with self._lock:
            if self.busy:
                return Reply(False, "A capture is running; reopen when it has finished.")
            order = app_order(loaded)
            self.pending = None
            self.versions = [
                ResultVersion(
                    i + 1, label, res, view, str(row.get("created_at", "")), None, store_version=row.get("version")
                )
                for i, (row, label, res, view) in enumerate(loaded[j] for j in order)
            ]
            # the visit's current version, as the store records it (explicitly, since schema 3)
            cur = next((j for j, (row, *_rest) in enumerate(loaded) if row.get("id") == current_id), len(loaded) - 1)
            self.current = order.index(cur)
            self.stored_versions = len(loaded)
            self.correction_note = ""
            self.stage = "result"
            self.capture = None
            self.saved_dir = Path(f"visit {visit_id}")
            self.saved_visit, self.wound_id = visit_id, wid
            self.session_ids = (patient, w["label"])
            when = visit["visited_at"].strftime("%Y-%m-%d %H:%M") if visit.get("visited_at") else ""
            # the status line is everyone's (viewers and connections that have not signed in): no identifiers
            # there; the one who reopened is told which patient and wound in their own reply
            self.message = f"Reopened: a saved visit of {when}."
        self._emit("stage")
        self._emit("result")
        return Reply(True, f"Reopened: patient {patient}, wound {w['label']}, {when}.")

    def reopen(self, path: str | Path, loader: Callable[[Path], Any]) -> Reply:
        """Show a saved session's versions again (``loader(version_folder) -> result``)."""
        p = Path(path)
        try:
            meta = json.loads((p / "session.json").read_text())
            loaded = []
            for row in meta["versions"]:
                res = loader(p / row["folder"])
                loaded.append((row, res, self.view_fn(res)))
        except (OSError, KeyError, json.JSONDecodeError, WoundviewError) as exc:
            return Reply(False, f"Could not reopen {p.name}: {exc}")
        with self._lock:
            if self.busy:
                return Reply(False, "A capture is running; reopen when it has finished.")
            self.pending = None
            self.versions = [
                ResultVersion(r["version"], r["label"], res, view, r["created"], r["processing_s"])
                for r, res, view in loaded
            ]
            self.current = min(max(int(meta.get("shown_version", 1)) - 1, 0), len(self.versions) - 1)
            self.correction_note = ""
            self.stage = "result"
            self.capture = None
            self.saved_dir = p
            self.session_ids = (meta["patient_id"], meta["wound_id"])
            self.message = f"Reopened: patient {meta['patient_id']}, wound {meta['wound_id']}, {meta['saved_at']}."
        self._emit("stage")
        self._emit("result")
        return Reply(True, self.message)
