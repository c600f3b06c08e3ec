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

Here: the live view, the capture and its measurement; the corrections are :mod:`.corrections`'s, saving and
reopening :mod:`.saving`'s (parts of :class:`AppController`), its data :mod:`.state`'s.
"""

from __future__ import annotations

import datetime
import inspect
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import WoundviewError
from ..types import CameraIntrinsics, Capture, RGBDFrame
from .corrections import Corrections
from .live import Hints, LiveConfig, capture_hints, decimate_cloud, overlay_mask, resize_width
from .saving import Saving, app_order, private_dir
from .state import (
    CaptureConfig,
    Event,
    KeyframeImage,
    PendingCorrection,
    Preliminary,
    Reply,
    ResultVersion,
    ResultView,
    Stage,
)

log = logging.getLogger(__name__)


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


def _accepts(fn: Callable[..., Any], name: str) -> bool:
    """Whether ``fn`` takes the keyword ``name`` (a stand-in pipeline may not: it gets no early results)."""
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False
    return name in params  # named: a **kwargs wrapper may forward it to a function that takes none


class AppController(Corrections, Saving):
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
        capture: CaptureConfig = CaptureConfig(),  # noqa: B008 — frozen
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
        private_dir(self.data_dir / "work")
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


#: the controller is the viser layer's one door: its data (:mod:`.state`) is imported from here
__all__ = [
    "AppController",
    "CaptureConfig",
    "Event",
    "KeyframeImage",
    "PendingCorrection",
    "Preliminary",
    "Reply",
    "ResultVersion",
    "ResultView",
    "Stage",
    "app_order",
    "quantize_like_folder",
]
