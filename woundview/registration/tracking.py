"""Open3D's RGB-D odometry as a pair solver (on one thread), and frame-to-frame tracking through a sweep."""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Sequence

import numpy as np

from ..progress import ProgressFn
from ..types import Capture
from .geometry import rotation_angle_rad
from .options import OdometryOptions

log = logging.getLogger(__package__)  # the package's one logger, "woundview.registration"


_THREAD_PIN_DEPTH = 0


@contextlib.contextmanager
def _one_thread(o3d):
    """Open3D on one thread inside (nested uses cost nothing); the caller's setting is restored after.

    Setting it costs about 1.5 ms a call (measured: 96 calls 0.14 s), so register_odometry pins it once
    around all its pair solves rather than per solve.
    """
    global _THREAD_PIN_DEPTH
    if _THREAD_PIN_DEPTH:
        _THREAD_PIN_DEPTH += 1
        try:
            yield
        finally:
            _THREAD_PIN_DEPTH -= 1
        return
    utility = o3d.utility
    threads = utility.get_max_threads()
    utility.set_max_threads(1)
    _THREAD_PIN_DEPTH = 1
    try:
        yield
    finally:
        _THREAD_PIN_DEPTH = 0
        utility.set_max_threads(threads)


class _Odometry:
    """Open3D tensor images of frames at one scale, built once per frame, and the pair solver."""

    def __init__(
        self,
        capture: Capture,
        scale: float,
        iterations: Sequence[int],
        opts: OdometryOptions,
        loss: tuple[float, float] | None = None,
    ) -> None:
        from .._o3d import open3d

        self.o3d = open3d()
        od = self.o3d.t.pipelines.odometry
        self.capture = capture
        self.scale = scale
        self.intr = capture.intrinsics if scale == 1.0 else capture.intrinsics.scaled(scale)
        self.K = self.o3d.core.Tensor(self.intr.K)
        self.criteria = [od.OdometryConvergenceCriteria(int(n)) for n in iterations]
        trunc, huber = loss or (opts.depth_outlier_trunc_m, opts.depth_huber_delta_m)
        self.params = od.OdometryLossParams(trunc, huber, opts.intensity_huber_delta)
        self.depth_max = opts.depth_max_m
        self._cache: dict[int, object] = {}
        self._levels = len(self.criteria)

    def image(self, pos: int):
        img = self._cache.get(pos)
        if img is None:
            import cv2

            f = self.capture.frames[pos]
            # a copy made here, inside determinism.run_pinned (register_odometry): Open3D's Image shares
            # the array's memory, and the frame's own buffer was allocated wherever the capture was read
            color, depth = np.array(f.color, copy=True, order="C"), f.depth_m
            if self.scale != 1.0:
                size = (self.intr.width, self.intr.height)
                color = cv2.resize(color, size, interpolation=cv2.INTER_AREA)
                depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
            from ..determinism import blind_left_border

            depth = blind_left_border(depth, self._levels)  # bit-identical poses (see determinism.py)
            Image = self.o3d.t.geometry.Image
            img = self.o3d.t.geometry.RGBDImage(
                Image(np.ascontiguousarray(color)), Image(np.ascontiguousarray(depth, dtype=np.float32))
            )
            self._cache[pos] = img
        return img

    def forget(self, pos: int) -> None:
        self._cache.pop(pos, None)

    def solve(self, source: int, target: int, init_T_target_source: np.ndarray) -> tuple[np.ndarray, float, float]:
        """T_target_source, fitness, inlier RMSE (metres) of one pair (Open3D never raises on failure)."""
        od = self.o3d.t.pipelines.odometry
        source_img, target_img = self.image(source), self.image(target)
        # the tensor odometry's reductions sum in thread order: with more than one thread two identical runs
        # differ (~0.3 µm a pair, a few dozen mesh vertices); one thread costs no CPU time (measured 1.30 vs
        # 1.16 s CPU for four pair solves).  The setting is process-wide, so the caller's value is restored.
        with _one_thread(self.o3d):
            try:
                r = od.rgbd_odometry_multi_scale(
                    source_img,
                    target_img,
                    self.K,
                    self.o3d.core.Tensor(np.asarray(init_T_target_source, float)),
                    1.0,
                    self.depth_max,
                    self.criteria,
                    od.Method.Hybrid,
                    self.params,
                )
            except RuntimeError as exc:  # "Singular 6x6 linear system detected": too few correspondences
                log.info("odometry %d -> %d failed: %s", source, target, str(exc).strip().splitlines()[-1][:200])
                return np.eye(4), 0.0, float("inf")
        T = r.transformation.numpy().astype(float)
        if not np.all(np.isfinite(T)):
            return np.eye(4), 0.0, float("inf")
        return T, float(r.fitness), float(r.inlier_rmse)


def _tracking_chain(keyframes: Sequence[int], max_pairs: int) -> list[int]:
    lo, hi = min(keyframes), max(keyframes)
    stride = max(1, math.ceil((hi - lo) / max(1, max_pairs)))
    return sorted(set(range(lo, hi + 1, stride)) | set(keyframes))


def _step_ok(T: np.ndarray, fitness: float, opts: OdometryOptions) -> str | None:
    if fitness < opts.min_track_fitness:
        return f"fitness {fitness:.2f} < {opts.min_track_fitness}"
    t = float(np.linalg.norm(T[:3, 3]))
    if t > opts.max_step_translation_m:
        return f"step of {1000 * t:.0f} mm > {1000 * opts.max_step_translation_m:.0f} mm"
    a = math.degrees(rotation_angle_rad(T))
    if a > opts.max_step_rotation_deg:
        return f"step of {a:.0f}° > {opts.max_step_rotation_deg:.0f}°"
    return None


def _track(
    odo: _Odometry, chain: list[int], opts: OdometryOptions, progress: ProgressFn | None, keyframes: Sequence[int] = ()
) -> tuple[dict[int, tuple[np.ndarray, int]], list[tuple[int, int, str]]]:
    """Per chain frame (``T_segmentstart_frame``, segment number), and the breaks between segments.

    Each step tracks frame b against the last good frame a (source b, target a)
    from a constant-velocity prediction; a failed step is retried from the
    identity and then bridged over up to ``max_skip`` frames.  Frames that
    cannot be linked start a new segment: the returned poses are per segment
    (``T_segmentstart_frame``) and ``breaks`` lists (a, b, why).  A *keyframe*
    bridged over (its own step failed) is a segment of its own, with the break
    that left it out: every keyframe has a pose and a segment, and no pair is
    refined for it from a guess (before, its missing pose ended ``measure`` with
    an internal error: family member 3103 at 12 frames).
    """
    poses: dict[int, np.ndarray] = {chain[0]: np.eye(4)}
    segment_of: dict[int, int] = {chain[0]: 0}
    breaks: list[tuple[int, int, str]] = []
    failed: dict[int, str] = {}  # why the step to a frame failed (its last try)
    velocity = np.eye(4)  # T_prev_cur of the last accepted step
    i = 0
    seg = 0
    n = len(chain)
    while i < n - 1:
        a = chain[i]
        linked = False
        why = ""
        for skip in range(0, opts.max_skip + 1):
            j = i + 1 + skip
            if j >= n:
                break
            b = chain[j]
            inits = [velocity] if skip == 0 else []
            inits.append(np.eye(4))
            for init in inits:
                T, fit, _ = odo.solve(b, a, init)
                why = _step_ok(T, fit, opts) or ""
                if not why:
                    break
            if not why:
                if skip:
                    log.warning("tracking: bridged over %d frame(s) after frame %d", skip, a)
                    for k in chain[i + 1 : j]:
                        if k in keyframes:  # a segment of its own: a number no tracked segment has
                            poses[k] = np.eye(4)
                            segment_of[k] = -1 - k
                            breaks.append(
                                (
                                    k,
                                    k,
                                    f"its own tracking step failed ({failed.get(k, '?')}) and tracking bridged over it",
                                )
                            )
                            log.warning("tracking bridged over keyframe %d: it has no tracked pose", k)
                poses[b] = poses[a] @ T
                segment_of[b] = seg
                velocity = T
                odo.forget(a)
                i = j
                linked = True
                break
            log.info("tracking step %d -> %d failed: %s", a, b, why)
            failed[b] = why
        if not linked:
            b = chain[i + 1]
            breaks.append((a, b, why))
            log.warning("tracking lost between frames %d and %d (%s)", a, b, why)
            seg += 1
            poses[b] = np.eye(4)
            segment_of[b] = seg
            velocity = np.eye(4)
            i += 1
        if progress:
            progress("tracking", i / (n - 1))
    return {k: (poses[k], segment_of[k]) for k in poses}, breaks
