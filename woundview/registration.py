"""Registration of keyframes to the reference keyframe: RGB-D odometry and ArUco markers.

Both methods return one :class:`KeyframeResult` per keyframe, the reference
first (identity).  A keyframe that did not converge, whose tracking jumped or
that shares too few marker corners with the reference is *kept in the list*
with ``kept=False`` and a ``reason``, and a warning is logged: it is never
silently used.

RGB-D odometry (Park et al. 2017, Open3D's tensor implementation).  Aligning
keyframes from the identity fails on a hand-held arc (evenly spaced views are up
to 60° apart), so we track through consecutive frames at reduced resolution,
with a stride when frames are many, using the previous step as the motion
prediction.  Tracking is millimetres off (up to 20 mm over a 73° arc on the
phantoms), so the keyframes are then placed by a pose graph of keyframe pairs
refined at full resolution (:func:`register_odometry` lists the steps): one
refinement of a keyframe against the reference alone either jumps to a wrong
minimum at 46–48° (the issue's leg phantom: kept 2.6° wrong) or is dropped
although right (a 73° pair here "jumped" 21 mm from a tracked pose that was
21 mm off); with every pair checked against the others a wrong one is voted out
and a keyframe no accepted pair links to the reference is dropped.  Measured on
2 shared cores (``shared/docs/libraries.md``): tensor hybrid odometry ≈ 47 ms
(default iterations) to ≈ 140 ms ((30, 20, 10)) a 640×480 pair, the legacy one
≈ 300 ms; (10, 5, 3) iterations diverge on some 5–9° steps, (30, 20, 10)
converge on all.

ArUco markers: corners detected with sub-pixel refinement, lifted to 3D by
intersecting each corner's ray with a robust quadratic surface fitted to the
depth around the marker (depth at a single corner is unreliable; a plane over
the marker alone tilts by degrees under D435-like noise: on the pis4 phantom
the median bed displacement was 0.64 mm with the marker's own pixels, 0.31 mm
with its quad scaled 1.6×, 0.16 mm scaled 3×, all 27 two-marker frames ≤ 0.3 mm),
then the rigid transform minimising the point-to-point error over the shared
corners (Kabsch/Umeyama without scale).
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError, ReconstructionError
from .io import grey
from .markers import MARKER_DICTIONARY, aruco_detector
from .methods import REGISTRATION_METHODS
from .progress import ProgressFn
from .types import CameraIntrinsics, Capture, RGBDFrame, apply, invert_rigid

log = logging.getLogger(__name__)


__all__ = [
    "KeyframeResult",
    "RegistrationResult",
    "OdometryOptions",
    "MarkerOptions",
    "REGISTRATION_METHODS",
    "register",
    "register_odometry",
    "register_markers",
    "kabsch",
    "rotation_angle_rad",
    "detect_markers",
    "MarkerObservation",
]


# --------------------------------------------------------------------------- results


@dataclass
class KeyframeResult:
    """How one keyframe was placed in the reference camera frame.

    ``index`` is the 0-based frame index in the capture's order.
    ``fitness`` (0..1) and ``rmse_m`` are those of the final alignment step:
    for odometry the refinement against the reference (fraction of pixels with
    a correspondence, inlier RMSE), for markers the fraction of the
    reference's corners shared and the Kabsch residual RMS.  The reference
    itself has fitness 1 and RMSE 0.
    """

    index: int
    T_reference_keyframe: np.ndarray
    kept: bool = True
    reason: str | None = None
    fitness: float | None = None
    rmse_m: float | None = None
    method: str = ""
    T_reference_keyframe_tracked: np.ndarray | None = None  # odometry: before refinement
    refine_shift_m: float | None = None  # odometry: how far refinement moved the keyframe's points
    refine_rotation_deg: float | None = None
    shared_corners: int | None = None  # markers
    marker_sides_m: dict[int, float] = field(default_factory=dict)  # markers: measured side per marker id
    warnings: list[str] = field(default_factory=list)

    def drop(self, reason: str) -> None:
        self.kept = False
        self.reason = reason
        log.warning("keyframe %d dropped: %s", self.index, reason)

    def warn(self, message: str) -> None:
        self.warnings.append(message)
        log.warning("keyframe %d: %s", self.index, message)

    def to_dict(self) -> dict:
        d = {
            "index": int(self.index),
            "kept": bool(self.kept),
            "reason": self.reason,
            "method": self.method,
            "fitness": None if self.fitness is None else float(self.fitness),
            "rmse_m": None if self.rmse_m is None else float(self.rmse_m),
            "T_reference_keyframe": np.asarray(self.T_reference_keyframe, float).tolist(),
            "warnings": list(self.warnings),
        }
        if self.refine_shift_m is not None:
            d["refine_shift_m"] = float(self.refine_shift_m)
            d["refine_rotation_deg"] = float(self.refine_rotation_deg or 0.0)
        if self.shared_corners is not None:
            d["shared_corners"] = int(self.shared_corners)
        if self.marker_sides_m:
            d["marker_sides_m"] = {str(k): float(v) for k, v in self.marker_sides_m.items()}
        return d


@dataclass
class RegistrationResult:
    keyframes: list[KeyframeResult]  # reference first
    timings_s: dict[str, float] = field(default_factory=dict)
    tracked_frames: list[int] = field(default_factory=list)  # odometry: frame positions on the tracking chain
    warnings: list[str] = field(default_factory=list)
    edges: list = field(default_factory=list)  # odometry: the keyframe pairs of the pose graph (GraphEdge)

    @property
    def kept(self) -> list[KeyframeResult]:
        return [k for k in self.keyframes if k.kept]


# --------------------------------------------------------------------------- options


@dataclass(frozen=True)
class OdometryOptions:
    """Parameters of tracked RGB-D odometry (see the module docstring for the measured choices).

    track_scale: image scale for frame-to-frame tracking (0.25 = 160×120 from 640×480).  Tracking only
        has to land inside the refinement's basin: on the pis4 phantom (5–6° steps) quarter-resolution
        tracking with (20, 10, 5) iterations is 4–6 mm off where half resolution with (30, 20, 10) is
        1–1.5 mm off, the refined poses are identical (0.015–0.04 mm bed displacement), and it costs
        about a quarter of the CPU time (0.9 s vs 4.0 s for 39 steps + 3 refinements).
    track_iterations: iterations per pyramid level, the coarsest first and the whole image last, as Open3D
        takes them (measured: (1, 20) at full resolution costs twice what (20, 1) does).
    track_max_pairs: at most this many tracking steps; more frames than that are tracked with a stride
        (20: a 40-frame sweep is tracked on every second frame, steps of 6–18°; tracking only has to land in
        the refinement's basin.  On the family's 46 members 1000–1015 and 2000–2029 with (10, 5) polish
        iterations against 40 and (20, 10): worst kept keyframe 0.070 vs 0.062 mm median, 0.218 vs 0.215 mm
        max, 4 of 4 kept on all, registration 2.24 vs 3.22 s CPU (docs/reconstruction.md, "Speed")).
    refine_scale, refine_iterations: the keyframe-to-reference refinement (full resolution by default;
        (20, 10, 5) iterations stop short on open3d-rgbd — frame 4 4.4 mm off its reference pose against
        1.6 mm with (30, 20, 10) — from a quarter-resolution track).
    depth_max_m: depth beyond this is ignored by odometry.
    depth_outlier_trunc_m, depth_huber_delta_m, intensity_huber_delta: Open3D's odometry loss parameters.
    min_track_fitness: a tracking step with fewer corresponding pixels than this fraction has failed.
    max_step_translation_m, max_step_rotation_deg: a tracking step larger than this is a jump.
    max_skip: on a failed step, try bridging over up to this many frames before declaring tracking lost.
    min_refine_fitness: a pair refinement with a lower fitness has not converged: the pair is not used.
    max_refine_shift, max_refine_rotation_deg: a pair refined from its tracked prediction that moves the
        wound region's points further than this fraction of their median depth (or rotates more than this)
        jumped to another minimum.  Quarter-resolution tracking is 4–6 mm off at 0.46 m on the phantoms
        (≈ 1 %), up to 21 mm over a 73° arc (and the issue's leg phantom 24–28 mm, where the refinement was
        right), and 13 mm at 2–3 m on open3d-rgbd (≈ 0.6 %): the limit is loose (8 %, 36 mm at 45 cm), since
        a pair that moved far is trusted only when other pairs confirm it (``max_bridge_shift``).
    refine_scale, refine_iterations: the first, wide-loss pass of a pair refined from tracking: (20, 10, 5) at
        half resolution (was (30, 20, 10); the tight pass after it decides the pose: on the 46 members below
        the worst kept keyframe moved ≤ 0.001 mm, and about 50 ms a pair less, docs/reconstruction.md "Session 6").
    polish_iterations, polish_depth_outlier_trunc_m, polish_depth_huber_delta_m: the second, tight-loss pass
        at full resolution (from tracking: (10, 5), measured with ``track_max_pairs`` above);
        polish_graph_iterations: the tight pass alone, for a pair
        predicted by the graph (already within a fraction of a millimetre): (5,), five iterations at full
        resolution and no half-resolution level (its pyramid level cost a call ≈ 25 ms before any iteration);
        on the 46 family members 1000–1015, 2000–2029 the worst kept keyframe median 0.070 → 0.057 mm, max
        0.218 → 0.221 mm against (10, 5), all ≤ 0.3 mm (docs/reconstruction.md, "Session 6").  On heel, 6 pairs 36–65° apart,
        max bed displacement 0.02–0.41 mm with the wide loss alone, 0.02–0.16 mm with (20, 10) tight,
        0.04–0.18 mm with (10, 5) tight; on pis3 a 23° pair from a 5 mm-off track was 0.51 mm off after
        half-resolution + (10, 5) and 0.27 mm after half-resolution + (20, 10).
    max_pair_deg: keyframe pairs further apart than this (by tracking) are not refined.
    max_graph_shift_m, max_graph_rotation_deg: a pair refined from the graph's prediction that moves further
        than this jumped.
    min_region_overlap: fraction of the source's wound-region points that must land on valid depth within
        10 mm in the target.
    residual_slack_m, grey_slack: how much worse than at its prediction a pair's median depth / grey
        residual over the wound region may end (noise), else it is not used.
    graph_max_error_m: after least squares, a pair whose wound region moves more than this between its own
        transform and the graph's is pruned (the worst first, then solved again).
    consensus_error_m: the agreement a pair needs with a spanning tree's placement to vote for it.
    max_bridge_shift, max_bridge_rotation_deg: a pair that is the only link to some keyframes (nothing
        checks it) is trusted only when its refinement stayed within this fraction of depth / angle of its
        prediction.
    region_margin_px: the wound region (mask or centred ellipse) grown by this many pixels.
    """

    track_scale: float = 0.25
    track_iterations: tuple[int, ...] = (20, 10, 5)
    track_max_pairs: int = 20
    refine_scale: float = 0.5
    refine_iterations: tuple[int, ...] = (20, 10, 5)
    depth_max_m: float = 3.0
    depth_outlier_trunc_m: float = 0.07
    depth_huber_delta_m: float = 0.05
    intensity_huber_delta: float = 0.1
    min_track_fitness: float = 0.3
    max_step_translation_m: float = 0.15
    max_step_rotation_deg: float = 20.0
    max_skip: int = 2
    min_refine_fitness: float = 0.2
    max_refine_shift: float = 0.08
    max_refine_rotation_deg: float = 8.0
    polish_iterations: tuple[int, ...] = (10, 5)
    polish_graph_iterations: tuple[int, ...] = (5,)
    polish_depth_outlier_trunc_m: float = 0.02
    polish_depth_huber_delta_m: float = 0.005
    max_pair_deg: float = 90.0
    max_graph_shift_m: float = 0.004
    max_graph_rotation_deg: float = 1.0
    min_region_overlap: float = 0.3
    residual_slack_m: float = 0.0001
    grey_slack: float = 0.005
    graph_max_error_m: float = 0.0005
    consensus_error_m: float = 0.002
    max_bridge_shift: float = 0.01
    max_bridge_rotation_deg: float = 1.5
    region_margin_px: int = 20


@dataclass(frozen=True)
class MarkerOptions:
    """ArUco marker registration.

    dictionary: an OpenCV predefined dictionary name (``cv2.aruco.DICT_*``).
    side_m: the printed side length of every marker (metres).
    side_tolerance: warn when a marker's side measured in 3D is off by more than this fraction.
    min_shared_corners: fewer corners shared with the reference → the keyframe is dropped.
    plane_inlier_m: depth pixels further than this from the fitted surface are ignored.
    depth_region_scale: the depth fitted around a marker is its quad scaled by this about its centre.
    min_shared_markers: a keyframe sharing fewer markers with the reference is dropped (one 13 mm marker
        leaves the rotation poorly determined: 1–3 mm bed displacement on the pis4 phantom).
    """

    dictionary: str = MARKER_DICTIONARY
    side_m: float = 0.013
    side_tolerance: float = 0.05
    min_shared_corners: int = 3
    plane_inlier_m: float = 0.002
    depth_region_scale: float = 3.0
    min_shared_markers: int = 2


# --------------------------------------------------------------------------- geometry helpers


def kabsch(P: np.ndarray, Q: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Rigid transform ``T`` (4×4) minimising Σ wᵢ‖T pᵢ − qᵢ‖² (Kabsch/Umeyama without scale).

    ``P`` (N, 3) are the source points, ``Q`` (N, 3) their targets; N ≥ 3 and
    not all on a line.  A reflection is never returned (det R = +1).
    """
    P = np.asarray(P, float)
    Q = np.asarray(Q, float)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape != Q.shape:
        raise InputError(f"kabsch: expected two (N, 3) arrays of the same shape, got {P.shape} and {Q.shape}")
    if len(P) < 3:
        raise InputError(f"kabsch: expected at least 3 point pairs, got {len(P)}")
    w = np.ones(len(P)) if weights is None else np.asarray(weights, float)
    if w.shape != (len(P),) or np.any(w < 0) or w.sum() <= 0:
        raise InputError("kabsch: weights must be (N,) non-negative with a positive sum")
    w = w / w.sum()
    mp, mq = w @ P, w @ Q
    H = (P - mp).T @ ((Q - mq) * w[:, None])
    U, S, Vt = np.linalg.svd(H)
    if S[1] < 1e-12 * max(S[0], 1e-300):
        raise InputError("kabsch: the points are collinear; the rotation is undetermined")
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = mq - R @ mp
    return T


def rotation_angle_rad(T: np.ndarray) -> float:
    c = (np.trace(np.asarray(T)[:3, :3]) - 1.0) / 2.0
    return float(math.acos(max(-1.0, min(1.0, c))))


def _mean_shift_m(T_a: np.ndarray, T_b: np.ndarray, points: np.ndarray) -> float:
    """Mean distance between the images of ``points`` under two transforms."""
    return float(np.linalg.norm(apply(T_a, points) - apply(T_b, points), axis=1).mean())


def _sample_points(frame: RGBDFrame, intr: CameraIntrinsics, step: int = 16, depth_max_m: float = 3.0) -> np.ndarray:
    d = frame.depth_m[::step, ::step]
    v, u = np.nonzero((d > 0) & (d < depth_max_m))
    return intr.backproject(u * step, v * step, d[v, u])


# --------------------------------------------------------------------------- odometry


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
        from ._o3d import open3d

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
            from .determinism import blind_left_border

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


@dataclass
class GraphEdge:
    """One keyframe-to-keyframe refinement of the pose graph (frame indices; ``T_target_source``)."""

    source: int
    target: int
    angle_deg: float  # between the two views, from the prediction
    init: str  # "tracking" or "graph": where the refinement started
    T_target_source: np.ndarray | None = None
    fitness: float = 0.0
    rmse_m: float = float("inf")
    shift_m: float = 0.0  # how far the refinement moved the wound region's points from the start
    rotation_deg: float = 0.0
    residual_m: float | None = None  # median |depth difference| over the wound region, after
    residual_init_m: float | None = None  # ... and at the start
    accepted: bool = False
    reason: str | None = None  # why not accepted / pruned
    graph_error_m: float | None = None  # after optimisation: max displacement of the region's points

    def to_dict(self) -> dict:
        return {
            "source": int(self.source),
            "target": int(self.target),
            "angle_deg": round(float(self.angle_deg), 3),
            "init": self.init,
            "fitness": float(self.fitness),
            "rmse_m": float(self.rmse_m),
            "shift_m": float(self.shift_m),
            "rotation_deg": float(self.rotation_deg),
            "residual_m": None if self.residual_m is None else float(self.residual_m),
            "residual_init_m": None if self.residual_init_m is None else float(self.residual_init_m),
            "accepted": bool(self.accepted),
            "reason": self.reason,
            "graph_error_m": None if self.graph_error_m is None else float(self.graph_error_m),
        }


class _Region:
    """A keyframe's wound region as sample points: camera-frame points, their grey values, and the frame's images."""

    def __init__(
        self,
        frame: RGBDFrame,
        intr: CameraIntrinsics,
        region: np.ndarray,
        max_points: int = 1500,
        depth_max_m: float = 3.0,
    ) -> None:

        self.frame = frame
        self.grey = grey(frame.color).astype(np.float32) / 255.0
        ok = region & (frame.depth_m > 0) & (frame.depth_m < depth_max_m)
        v, u = np.nonzero(ok)
        if len(u) > max_points:  # an even, deterministic thinning
            pick = np.linspace(0, len(u) - 1, max_points).round().astype(np.int64)
            v, u = v[pick], u[pick]
        self.points = intr.backproject(u, v, frame.depth_m[v, u].astype(float))
        self.values = self.grey[v, u]


def _region_residual(
    src: _Region, tgt: _Region, T_target_source: np.ndarray, intr: CameraIntrinsics, gate_m: float = 0.01
) -> tuple[float, float, float]:
    """Median |depth difference| (m), median |grey difference| and overlap of ``src``'s region seen from ``tgt``.

    The source's wound-region points are moved into the target camera and projected; the target's depth and
    grey value at that pixel are compared with the point's depth and grey value.  Points whose depth differs
    by more than ``gate_m`` (occluded, off the surface) count against the overlap, not the medians.
    """
    if not len(src.points):
        return float("inf"), float("inf"), 0.0
    q = apply(T_target_source, src.points)
    z = q[:, 2]
    front = z > 1e-6
    u = np.full(len(q), -1, np.int64)
    v = np.full(len(q), -1, np.int64)
    u[front] = np.round(intr.fx * q[front, 0] / z[front] + intr.cx).astype(np.int64)
    v[front] = np.round(intr.fy * q[front, 1] / z[front] + intr.cy).astype(np.int64)
    inside = front & (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
    d = np.zeros(len(q))
    d[inside] = tgt.frame.depth_m[v[inside], u[inside]]
    dz = np.abs(z - d)
    good = inside & (d > 0) & (dz < gate_m)
    if not good.any():
        return float("inf"), float("inf"), 0.0
    dI = np.abs(src.values[good] - tgt.grey[v[good], u[good]])
    return float(np.median(dz[good])), float(np.median(dI)), float(good.mean())


def _max_displacement_m(T_a: np.ndarray, T_b: np.ndarray, points: np.ndarray) -> float:
    if not len(points):
        return 0.0
    return float(np.linalg.norm(apply(T_a, points) - apply(T_b, points), axis=1).max())


def _skew(v: np.ndarray) -> np.ndarray:
    """(N, 3) → (N, 3, 3) cross-product matrices."""
    z = np.zeros(len(v))
    return np.stack(
        [
            np.stack([z, -v[:, 2], v[:, 1]], -1),
            np.stack([v[:, 2], z, -v[:, 0]], -1),
            np.stack([-v[:, 1], v[:, 0], z], -1),
        ],
        1,
    )


def _exp_se3(xi: np.ndarray) -> np.ndarray:
    """exp of a twist (ω, v) as a 4×4 rigid transform (rotation by Rodrigues, translation to first order)."""
    w, v = xi[:3], xi[3:]
    th = float(np.linalg.norm(w))
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th < 1e-12:
        R = np.eye(3) + K
    else:
        R = np.eye(3) + math.sin(th) / th * K + (1 - math.cos(th)) / th**2 * K @ K
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, v
    return T


def _optimise(
    nodes: list[int],
    poses: dict[int, np.ndarray],
    edges: list[GraphEdge],
    ref: int,
    regions: dict,
    opts: OdometryOptions,
    points_per_edge: int = 100,
) -> dict[int, np.ndarray]:
    """Least squares over the pose graph, the reference fixed: ``T_reference_node`` of every node.

    Each pair's residual is the displacement of its source's wound-region points between the pair's
    transform and the one the node poses imply, ``inverse(X_t) X_s p − T_ts p``, so a pair weighs in where
    the wound is.  Levenberg–Marquardt (Gauss–Newton steps on right-multiplied twists, damped when a step does
    not lower the cost), in numpy: the same numbers on any thread count.  (Open3D's ``global_optimization``
    was tried first: its line process weighs an edge by its residual at the start, and from a start built on
    a wrong pair it pruned the right ones and kept the wrong one.)
    """
    free = [n for n in nodes if n != ref]
    col = {n: 6 * i for i, n in enumerate(free)}
    X = {n: np.asarray(poses[n], float).copy() for n in nodes}
    X[ref] = np.eye(4)
    pts = {}
    for e in edges:
        P = regions[e.source].points
        if len(P) > points_per_edge:
            P = P[np.linspace(0, len(P) - 1, points_per_edge).round().astype(np.int64)]
        pts[id(e)] = (P, apply(e.T_target_source, P))

    def residuals(X):
        return np.concatenate(
            [(apply(invert_rigid(X[e.target]) @ X[e.source], pts[id(e)][0]) - pts[id(e)][1]).ravel() for e in edges]
        )

    r = residuals(X)
    cost = float(r @ r)
    lam = 1e-6
    for _ in range(50):
        if not free:
            break
        rows = []
        for e in edges:
            P = pts[id(e)][0]
            A = invert_rigid(X[e.target]) @ X[e.source]
            q = apply(A, P)
            J = np.zeros((len(P), 3, 6 * len(free)))
            if e.source in col:
                c = col[e.source]
                J[:, :, c : c + 3] = -A[:3, :3] @ _skew(P)
                J[:, :, c + 3 : c + 6] = A[:3, :3]
            if e.target in col:
                c = col[e.target]
                J[:, :, c : c + 3] = _skew(q)
                J[:, :, c + 3 : c + 6] = -np.eye(3)
            rows.append(J.reshape(-1, 6 * len(free)))
        J = np.concatenate(rows)
        H, g = J.T @ J, J.T @ r
        while True:
            step = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), g)
            Xn = dict(X)
            for n in free:
                Xn[n] = X[n] @ _exp_se3(step[col[n] : col[n] + 6])
                U, _, Vt = np.linalg.svd(Xn[n][:3, :3])  # keep the rotation orthonormal
                Xn[n][:3, :3] = U @ Vt
            rn = residuals(Xn)
            cn = float(rn @ rn)
            if cn <= cost or lam > 1e6:
                break
            lam *= 10.0
        if cn > cost:
            break
        done = cost - cn <= 1e-15 + 1e-12 * cost or float(np.abs(step).max()) < 1e-12
        X, r, cost, lam = Xn, rn, cn, max(lam / 10.0, 1e-9)
        if done:
            break
    return X


def _components(nodes: Sequence[int], edges: Sequence[GraphEdge]) -> dict[int, int]:
    """Node → the smallest node of its connected component over ``edges``."""
    parent = {n: n for n in nodes}

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for e in edges:
        a, b = find(e.source), find(e.target)
        if a != b:
            parent[max(a, b)] = min(a, b)
    return {n: find(n) for n in nodes}


def _chain_poses(root: int, nodes: Sequence[int], edges: Sequence[GraphEdge]) -> dict[int, np.ndarray]:
    """``T_root_node`` composed along a breadth-first tree of ``edges`` (strongest edges first)."""
    adj: dict[int, list[tuple[int, np.ndarray, float]]] = {n: [] for n in nodes}
    for e in edges:
        adj[e.target].append((e.source, e.T_target_source, e.fitness))
        adj[e.source].append((e.target, invert_rigid(e.T_target_source), e.fitness))
    out = {root: np.eye(4)}
    queue = [root]
    while queue:
        a = queue.pop(0)
        for b, T_a_b, _ in sorted(adj[a], key=lambda t: (-t[2], t[0])):
            if b not in out:
                out[b] = out[a] @ T_a_b
                queue.append(b)
    return out


def register_odometry(
    capture: Capture,
    keyframes: Sequence[int],
    *,
    options: OdometryOptions | None = None,
    masks: dict[int, np.ndarray] | None = None,
    progress: ProgressFn | None = None,
) -> RegistrationResult:
    """Place ``keyframes`` (frame positions, the reference first) by tracked odometry and a pose graph (below)."""
    from ._o3d import open3d
    from .determinism import run_pinned

    def pinned():  # every buffer Open3D's odometry sees is allocated in there (_Odometry.image copies the frames)
        with _one_thread(open3d()):
            return _register_odometry(capture, keyframes, options=options, masks=masks, progress=progress)

    return run_pinned(pinned)


def _register_odometry(
    capture: Capture,
    keyframes: Sequence[int],
    *,
    options: OdometryOptions | None = None,
    masks: dict[int, np.ndarray] | None = None,
    progress: ProgressFn | None = None,
) -> RegistrationResult:
    """Place ``keyframes`` (frame positions, the reference first) by tracked odometry and a pose graph.

    1. Track every frame between the first and the last keyframe at reduced resolution (``_track``).
    2. Refine keyframe pairs at full resolution, the views closest in angle first, each from the best
       prediction there is: the graph of pairs already accepted when it links the two, else tracking.  A pair
       is accepted when it converged, did not move the wound region further from its prediction than the
       prediction can be wrong, and left the wound region's depth residual no worse than the prediction's.
    3. Optimise the graph of accepted pairs (Open3D's robust Levenberg–Marquardt, the reference fixed), then
       drop the pair that disagrees most with the optimised poses while one disagrees by more than
       ``graph_max_error_m`` over its wound region, and optimise again.
    4. A keyframe linked to the reference by accepted pairs is kept at its optimised pose; one that is not
       (no pair converged, every pair disagreed, or tracking was lost) is dropped with the reason.
    """
    from .keyframes import wound_region

    opts = options or OdometryOptions()
    keyframes = list(keyframes)
    if not keyframes:
        raise InputError("register_odometry: no keyframes given")
    ref = keyframes[0]
    intr = capture.intrinsics
    t0 = time.perf_counter()
    chain = _tracking_chain(keyframes, opts.track_max_pairs)
    tracker = _Odometry(capture, opts.track_scale, opts.track_iterations, opts)
    poses, breaks = _track(tracker, chain, opts, progress, keyframes=set(keyframes))
    t1 = time.perf_counter()

    idx_of = {p: capture.frames[p].index for p in keyframes}
    pos_of = {i: p for p, i in idx_of.items()}
    kf_ids = [idx_of[p] for p in keyframes]
    ref_id = idx_of[ref]
    regions = {
        idx_of[p]: _Region(
            capture.frames[p],
            intr,
            _dilated(wound_region(capture.frames[p], masks), opts),
            depth_max_m=opts.depth_max_m,
        )
        for p in keyframes
    }
    seg = {idx_of[p]: poses[p][1] for p in keyframes}
    T_track = {idx_of[p]: poses[p][0] for p in keyframes}  # T_segmentstart_keyframe

    def tracked(a: int, b: int) -> np.ndarray:  # T_a_b from tracking (frame indices)
        return invert_rigid(T_track[a]) @ T_track[b]

    pairs = []
    for i, a in enumerate(kf_ids):
        for b in kf_ids[i + 1 :]:  # a comes first in the keyframe list: it is the target
            if seg[a] != seg[b]:
                continue
            ang = math.degrees(rotation_angle_rad(tracked(a, b)))
            if ang <= opts.max_pair_deg:
                pairs.append((ang, a, b))
    pairs.sort()
    tight = (opts.polish_depth_outlier_trunc_m, opts.polish_depth_huber_delta_m)
    refiner = (
        _Odometry(capture, opts.refine_scale, opts.refine_iterations, opts),
        _Odometry(capture, 1.0, opts.polish_iterations, opts, loss=tight),
        _Odometry(capture, 1.0, opts.polish_graph_iterations, opts, loss=tight),
    )
    if refiner[2]._levels == refiner[1]._levels:  # the same full-resolution images (and blinded border)
        refiner[2]._cache = refiner[1]._cache
    edges: list[GraphEdge] = []
    accepted: list[GraphEdge] = []
    for n_pair, (ang, tgt, src) in enumerate(pairs):
        comp = _components(kf_ids, accepted)
        if comp[tgt] == comp[src]:
            chainp = _chain_poses(comp[tgt], kf_ids, accepted)
            init, how = invert_rigid(chainp[tgt]) @ chainp[src], "graph"
        else:
            init, how = tracked(tgt, src), "tracking"
        e = _refine_pair(refiner, regions, intr, pos_of, src, tgt, ang, init, how, opts)
        if not e.accepted and how == "graph":
            # the graph's prediction may rest on a pair that is itself wrong (the consensus finds that out
            # later): refine from tracking as well, and let the votes decide between them
            alt = _refine_pair(refiner, regions, intr, pos_of, src, tgt, ang, tracked(tgt, src), "tracking", opts)
            if alt.accepted:
                log.info("pair %d -> %d: from the graph %s; from tracking accepted", e.source, e.target, e.reason)
                e = alt
        if e.accepted:
            accepted.append(e)
        else:
            log.info("pair %d -> %d rejected: %s", e.source, e.target, e.reason)
        edges.append(e)
        if progress:
            progress("refining keyframe pairs", (n_pair + 1) / max(1, len(pairs)))
    optimised, _ = _prune_and_optimise(kf_ids, ref_id, accepted, regions, opts)
    t2 = time.perf_counter()

    results: list[KeyframeResult] = []
    for pos in keyframes:
        idx = idx_of[pos]
        mine = [e for e in edges if idx in (e.source, e.target)]
        if pos == ref:
            results.append(
                KeyframeResult(
                    idx, np.eye(4), fitness=1.0, rmse_m=0.0, method="odometry", T_reference_keyframe_tracked=np.eye(4)
                )
            )
            continue
        if seg[idx] != seg[ref_id]:
            # its own bridged-over break (a, a), else the first break between it and the reference
            a, b, why = next(
                ((a, b, w) for a, b, w in breaks if a == b == pos),
                next(
                    (
                        (a, b, w)
                        for a, b, w in breaks
                        if a != b and min(a, b) >= min(pos, ref) and max(a, b) <= max(pos, ref)
                    ),
                    breaks[0],
                ),
            )
            kf = KeyframeResult(idx, np.full((4, 4), np.nan), method="odometry")
            kf.drop(
                why
                if a == b
                else f"tracking lost between frames {capture.frames[a].index} and {capture.frames[b].index} ({why})"
            )
            results.append(kf)
            continue
        T_tracked = tracked(ref_id, idx)
        kept = idx in optimised
        kf = KeyframeResult(
            idx, optimised[idx] if kept else T_tracked, method="odometry", T_reference_keyframe_tracked=T_tracked
        )
        pool = [e for e in mine if e.accepted] if kept else mine
        if pool:
            best = max(pool, key=lambda e: e.fitness)
            kf.fitness, kf.rmse_m = best.fitness, best.rmse_m
        pts = _sample_points(capture.frames[pos], intr, depth_max_m=opts.depth_max_m)
        if len(pts):
            kf.refine_shift_m = _mean_shift_m(kf.T_reference_keyframe, T_tracked, pts)
        kf.refine_rotation_deg = math.degrees(rotation_angle_rad(invert_rigid(T_tracked) @ kf.T_reference_keyframe))
        if not kept:
            failed = [e for e in mine if not e.accepted]
            if not mine:
                kf.drop(f"no other keyframe within {opts.max_pair_deg:.0f}° of its view to register it to")
            elif failed:
                kf.drop(
                    "its registration to the other keyframes did not hold: "
                    + "; ".join(f"with frame {e.target if e.source == idx else e.source}: {e.reason}" for e in failed)
                )
            else:
                kf.drop("it is registered only to keyframes that are not linked to the reference")
        results.append(kf)
    warnings = [
        f"frame {capture.frames[a].index}: {w}"
        if a == b
        else f"tracking lost between frames {capture.frames[a].index} and {capture.frames[b].index}: {w}"
        for a, b, w in breaks
    ]
    return RegistrationResult(
        results,
        {"tracking": t1 - t0, "refinement": t2 - t1},
        tracked_frames=[capture.frames[p].index for p in chain],
        warnings=warnings,
        edges=edges,
    )


def _refine_pair(
    refiner: tuple[_Odometry, _Odometry, _Odometry],
    regions: dict[int, _Region],
    intr: CameraIntrinsics,
    pos_of: dict[int, int],
    src: int,
    tgt: int,
    angle_deg: float,
    init: np.ndarray,
    how: str,
    opts: OdometryOptions,
) -> GraphEdge:
    """Refine ``src`` against ``tgt`` (frame indices) from ``init`` and judge the result.

    From a tracked prediction (millimetres off) a first pass with a wide loss brings the pair into the basin,
    then a pass at full resolution with a tight loss (``polish_*``) aligns it; a prediction from the graph is
    already within a fraction of a millimetre and gets the tight pass alone.  The tight loss is what makes a
    pair accurate (heel, 4 pairs 36–65° apart: 0.02–0.41 mm bed displacement with the wide loss, 0.02–0.16 mm
    with the tight one) but alone from a 6 mm / 1.5° start it once converged 8.5 mm off.
    """
    e = GraphEdge(src, tgt, angle_deg, how)
    coarse, fine, fine_short = refiner
    start = init
    if how == "tracking":
        start, fit, _ = coarse.solve(pos_of[src], pos_of[tgt], init)
        if fit <= 0.0:
            start = init
    T, fit, rmse = (fine if how == "tracking" else fine_short).solve(pos_of[src], pos_of[tgt], start)
    e.T_target_source, e.fitness, e.rmse_m = T, fit, rmse
    pts = regions[src].points
    e.shift_m = _max_displacement_m(T, init, pts)
    e.rotation_deg = math.degrees(rotation_angle_rad(invert_rigid(init) @ T))
    after = _region_residual(regions[src], regions[tgt], T, intr)
    before = _region_residual(regions[src], regions[tgt], init, intr)
    e.residual_m, e.residual_init_m = after[0], before[0]
    depth = float(np.median(pts[:, 2])) if len(pts) else 0.0
    if how == "graph":
        shift_limit, rot_limit = opts.max_graph_shift_m, opts.max_graph_rotation_deg
    else:
        shift_limit, rot_limit = opts.max_refine_shift * depth, opts.max_refine_rotation_deg
    if not np.all(np.isfinite(T)) or fit < opts.min_refine_fitness:
        e.reason = f"refinement did not converge (fitness {fit:.2f} < {opts.min_refine_fitness})"
    elif e.shift_m > shift_limit or e.rotation_deg > rot_limit:
        e.reason = (
            f"refinement jumped {1000 * e.shift_m:.1f} mm / {e.rotation_deg:.1f}° from its {how} prediction "
            f"(limits {1000 * shift_limit:.0f} mm / {rot_limit:.1f}°)"
        )
    elif after[2] < opts.min_region_overlap:
        e.reason = (
            f"the wound region overlaps the other view by {100 * after[2]:.0f} % "
            f"(< {100 * opts.min_region_overlap:.0f} %)"
        )
    elif after[0] > before[0] + opts.residual_slack_m or after[1] > before[1] + opts.grey_slack:
        e.reason = (
            f"refinement made the wound region's residual worse than its {how} prediction (depth "
            f"{1000 * before[0]:.2f} -> {1000 * after[0]:.2f} mm, grey {before[1]:.3f} -> {after[1]:.3f})"
        )
    else:
        e.accepted = True
    return e


def _is_bridge(edge: GraphEdge, edges: Sequence[GraphEdge], nodes: Sequence[int]) -> bool:
    """True when ``edge`` lies on no cycle of ``edges`` (removing it disconnects its two keyframes)."""
    comp = _components(nodes, [e for e in edges if e is not edge])
    return comp[edge.source] != comp[edge.target]


def _consensus(
    kf_ids: list[int], ref: int, edges: list[GraphEdge], regions: dict, opts: OdometryOptions, max_trees: int = 5000
) -> list[GraphEdge]:
    """The largest set of pairs that agree with one placement of the keyframes; the others are marked pruned.

    Least squares spreads one wrong pair over its neighbours, and two wrong pairs that close a cycle of their
    own can outvote a right one, so the outliers are found first: every spanning tree of the pairs linked to
    the reference places the keyframes by composing its pairs, and the tree whose placement agrees with the
    most pairs (within ``consensus_error_m`` over their wound regions; ties: the smaller summed disagreement)
    wins.  Four keyframes have at most 16 trees; above ``max_trees`` candidate trees the pairs are taken
    greedily, most trusted (smallest shift from their prediction) first, each kept if it agrees.
    """
    from itertools import combinations

    comp = _components(kf_ids, edges)
    nodes = [n for n in kf_ids if comp[n] == comp[ref]]
    sub = [e for e in edges if comp[e.source] == comp[ref]]
    if len(nodes) < 3 or len(sub) < len(nodes):  # a tree or less: nothing to vote with
        return list(edges)

    def errors(X):
        return [
            _max_displacement_m(e.T_target_source, invert_rigid(X[e.target]) @ X[e.source], regions[e.source].points)
            for e in sub
        ]

    best_key, best_err = None, None
    k = len(nodes) - 1
    if math.comb(len(sub), k) <= max_trees:
        for tree in combinations(sub, k):
            c = _components(nodes, tree)
            if len(set(c.values())) != 1:
                continue
            err = errors(_chain_poses(ref, nodes, list(tree)))
            inl = [x <= opts.consensus_error_m for x in err]
            key = (sum(inl), -sum(x for x, i in zip(err, inl) if i))
            if best_key is None or key > best_key:
                best_key, best_err = key, err
    else:
        chosen: list[GraphEdge] = []
        for e in sorted(sub, key=lambda e: (e.shift_m, e.source, e.target)):
            trial = chosen + [e]
            c = _components(nodes, chosen)
            if c[e.source] == c[e.target]:
                X = _chain_poses(ref, nodes, chosen)
                if (
                    _max_displacement_m(
                        e.T_target_source, invert_rigid(X[e.target]) @ X[e.source], regions[e.source].points
                    )
                    > opts.consensus_error_m
                ):
                    continue
            chosen = trial
        comp_b = _components(nodes, chosen)
        linked = [n for n in nodes if comp_b[n] == comp_b[ref]]
        best_err = errors({**{n: np.eye(4) for n in nodes}, **_chain_poses(ref, linked, chosen)})
    keep = []
    for e, err in zip(sub, best_err):
        if err <= opts.consensus_error_m:
            keep.append(e)
        else:
            e.accepted = False
            e.graph_error_m = err
            e.reason = (
                f"disagrees with the other pairs by {1000 * err:.1f} mm over the wound region "
                f"(limit {1000 * opts.consensus_error_m:.1f} mm)"
            )
            log.info("pair %d -> %d voted out: %s", e.source, e.target, e.reason)
    return keep + [e for e in edges if e not in sub]


def _prune_and_optimise(
    kf_ids: list[int], ref: int, accepted: list[GraphEdge], regions: dict, opts: OdometryOptions
) -> tuple[dict[int, np.ndarray], dict[int, str]]:
    """``T_reference_keyframe`` of the keyframes the graph places, and why each other linked keyframe is not.

    Least squares over the pairs linked to the reference; while a pair disagrees with the optimised poses by
    more than ``graph_max_error_m`` (max over its wound region), the worst one is pruned and the graph solved
    again.  A pair on a cycle is checked by the others; a pair that is the only link to some keyframes (a
    bridge) is checked by nothing, so it is trusted only when the refinement stayed within
    ``max_bridge_shift`` of its depth and ``max_bridge_rotation_deg`` of the prediction it started from.
    """
    live = _consensus(kf_ids, ref, accepted, regions, opts)
    unplaced: dict[int, str] = {}
    while True:
        comp = _components(kf_ids, live)
        nodes = [n for n in kf_ids if comp[n] == comp[ref]]
        sub = [e for e in live if comp[e.source] == comp[ref]]
        if not sub:
            return {ref: np.eye(4)}, unplaced
        optimised = _optimise(nodes, _chain_poses(ref, nodes, sub), sub, ref, regions, opts)
        worst, worst_err = None, 0.0
        for e in sub:
            pred = invert_rigid(optimised[e.target]) @ optimised[e.source]
            e.graph_error_m = _max_displacement_m(e.T_target_source, pred, regions[e.source].points)
            if e.graph_error_m > worst_err:
                worst, worst_err = e, e.graph_error_m
        if worst is not None and worst_err > opts.graph_max_error_m:
            worst.accepted = False
            worst.reason = (
                f"disagrees with the other pairs by {1000 * worst_err:.2f} mm over the wound region "
                f"(limit {1000 * opts.graph_max_error_m:.2f} mm)"
            )
            log.info("pair %d -> %d pruned: %s", worst.source, worst.target, worst.reason)
            live.remove(worst)
            continue
        untrusted = []
        for e in sub:
            if not _is_bridge(e, sub, nodes):
                continue
            depth = float(np.median(regions[e.source].points[:, 2])) if len(regions[e.source].points) else 0.0
            limit = opts.max_bridge_shift * depth
            if e.shift_m > limit or e.rotation_deg > opts.max_bridge_rotation_deg:
                untrusted.append(e)
                e.accepted = False
                e.reason = (
                    f"the only link between its keyframes, and its refinement moved {1000 * e.shift_m:.1f} mm "
                    f"/ {e.rotation_deg:.1f}° from the {e.init} prediction (an unchecked link must stay "
                    f"within {1000 * limit:.1f} mm / {opts.max_bridge_rotation_deg:.1f}°)"
                )
        if not untrusted:
            return optimised, unplaced
        for e in untrusted:
            log.info("pair %d -> %d not trusted: %s", e.source, e.target, e.reason)
            live.remove(e)


def _dilated(region: np.ndarray, opts: OdometryOptions) -> np.ndarray:
    """The wound region grown by ``region_margin_px`` (the skin just around the wound constrains it too)."""
    import cv2

    k = 2 * int(opts.region_margin_px) + 1
    return cv2.dilate(region.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))).astype(bool)


# --------------------------------------------------------------------------- markers


@dataclass
class MarkerObservation:
    """One marker seen in one frame: its id, 2D corners (4, 2) in pixels, 3D corners (4, 3) in metres (NaN if unknown)."""

    marker_id: int
    corners_px: np.ndarray
    corners_m: np.ndarray
    side_m: float | None  # mean of the four sides measured in 3D


def _marker_plane_corners(
    frame: RGBDFrame, intr: CameraIntrinsics, corners: np.ndarray, inlier_m: float, region_scale: float = 1.0
) -> np.ndarray:
    """Lift 4 corners to 3D: intersect their rays with a robust surface fitted to the depth around the marker.

    The depth pixels of the marker's quad scaled by ``region_scale`` about its centre are fitted with a
    quadratic height field over their plane (the skin around a marker is smooth but curved), refitted
    twice without the points further than ``inlier_m`` / 3 MAD; each corner's ray is then intersected
    with it (Newton steps from the plane intersection).
    """
    import cv2

    H, W = frame.shape
    centre = corners.mean(axis=0)
    quad = centre + region_scale * (corners - centre)
    mask = np.zeros((H, W), np.uint8)
    cv2.fillConvexPoly(mask, np.round(quad).astype(np.int32), 1)
    mask = cv2.erode(mask, np.ones((3, 3), np.uint8))  # keep away from the region's edge
    v, u = np.nonzero(mask & (frame.depth_m > 0))
    nan = np.full((4, 3), np.nan)
    if len(u) < 20:
        return nan
    P = intr.backproject(u, v, frame.depth_m[v, u].astype(float))
    c = P.mean(axis=0)
    _, _, Vt = np.linalg.svd(P - c, full_matrices=False)
    e1, e2, n = Vt
    L = (P - c) @ np.stack([e1, e2, n]).T

    def basis(x, y):
        return np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=-1)

    keep = np.ones(len(P), bool)
    B = basis(L[:, 0], L[:, 1])
    coef = np.zeros(6)
    for _ in range(3):
        coef, *_ = np.linalg.lstsq(B[keep], L[keep, 2], rcond=None)
        dist = np.abs(L[:, 2] - B @ coef)
        scale = max(1.4826 * np.median(dist[keep]), 1e-4)
        keep = dist < min(inlier_m, 3 * scale)
        if keep.sum() < 20:
            return nan
    rays = np.stack([(corners[:, 0] - intr.cx) / intr.fx, (corners[:, 1] - intr.cy) / intr.fy, np.ones(4)], axis=1)
    R = np.stack([e1, e2, n])
    o = -c @ R.T  # the camera centre in local coordinates
    d = rays @ R.T
    if np.any(np.abs(d[:, 2]) < 1e-6):
        return nan
    s = (coef[0] - o[2]) / d[:, 2]  # plane z = coef[0] first, then Newton on z(s) - f(x(s), y(s))
    for _ in range(5):
        x, y, z = (o + s[:, None] * d).T
        f = basis(x, y) @ coef
        dfdx = coef[1] + 2 * coef[3] * x + coef[4] * y
        dfdy = coef[2] + coef[4] * x + 2 * coef[5] * y
        g = z - f
        dg = d[:, 2] - dfdx * d[:, 0] - dfdy * d[:, 1]
        s = s - g / np.where(np.abs(dg) < 1e-9, 1e-9, dg)
    return rays * s[:, None]


def detect_markers(
    frame: RGBDFrame, intr: CameraIntrinsics, options: MarkerOptions | None = None, detector=None
) -> dict[int, MarkerObservation]:
    """ArUco markers in one frame with their corners lifted to 3D, keyed by marker id.

    A marker seen twice in one frame is ambiguous and left out.
    """

    opts = options or MarkerOptions()
    det = detector or aruco_detector(opts.dictionary)
    gray = grey(frame.color)
    corners, ids, _ = det.detectMarkers(gray)
    out: dict[int, MarkerObservation] = {}
    if ids is None:
        return out
    ids = ids.reshape(-1)
    for c, mid in zip(corners, ids):
        mid = int(mid)
        if np.count_nonzero(ids == mid) > 1:
            continue
        c2 = c.reshape(4, 2).astype(float)
        c3 = _marker_plane_corners(frame, intr, c2, opts.plane_inlier_m, opts.depth_region_scale)
        side = None
        if np.all(np.isfinite(c3)):
            side = float(np.mean([np.linalg.norm(c3[k] - c3[(k + 1) % 4]) for k in range(4)]))
        out[mid] = MarkerObservation(mid, c2, c3, side)
    return out


def register_markers(
    capture: Capture,
    keyframes: Sequence[int],
    *,
    options: MarkerOptions | None = None,
    progress: ProgressFn | None = None,
) -> RegistrationResult:
    """Place ``keyframes`` (frame positions, the reference first) from ArUco marker corners."""
    opts = options or MarkerOptions()
    keyframes = list(keyframes)
    if not keyframes:
        raise InputError("register_markers: no keyframes given")
    t0 = time.perf_counter()
    det = aruco_detector(opts.dictionary)
    intr = capture.intrinsics
    obs = {}
    for n, pos in enumerate(keyframes):
        obs[pos] = detect_markers(capture.frames[pos], intr, opts, det)
        if progress:
            progress("detecting markers", (n + 1) / len(keyframes))
    ref = keyframes[0]
    ref_idx = capture.frames[ref].index
    if not obs[ref]:
        raise ReconstructionError(
            f"no {opts.dictionary} ArUco marker found in the reference frame {ref_idx}: "
            f"use --registration odometry or put the markers in view"
        )
    results: list[KeyframeResult] = []
    n_ref_corners = sum(int(np.isfinite(o.corners_m).all(axis=1).sum()) for o in obs[ref].values())
    for pos in keyframes:
        idx = capture.frames[pos].index
        sides = {m: o.side_m for m, o in obs[pos].items() if o.side_m is not None}
        kf = KeyframeResult(
            idx, np.eye(4) if pos == ref else np.full((4, 4), np.nan), method="markers", marker_sides_m=sides
        )
        for m, s in sides.items():
            if abs(s - opts.side_m) > opts.side_tolerance * opts.side_m:
                kf.warn(
                    f"marker {m} measures {1000 * s:.1f} mm in 3D, expected {1000 * opts.side_m:.1f} mm "
                    f"(off by more than {100 * opts.side_tolerance:.0f} %: bad depth or intrinsics)"
                )
        if pos == ref:
            kf.fitness, kf.rmse_m, kf.shared_corners = 1.0, 0.0, n_ref_corners
            results.append(kf)
            continue
        P, Q = [], []
        for m, o in obs[pos].items():
            r = obs[ref].get(m)
            if r is None:
                continue
            ok = np.isfinite(o.corners_m).all(axis=1) & np.isfinite(r.corners_m).all(axis=1)
            P.append(o.corners_m[ok])
            Q.append(r.corners_m[ok])
        P = np.concatenate(P) if P else np.zeros((0, 3))
        Q = np.concatenate(Q) if Q else np.zeros((0, 3))
        kf.shared_corners = len(P)
        shared_markers = sum(1 for m in obs[pos] if m in obs[ref])
        if len(P) >= opts.min_shared_corners and shared_markers < opts.min_shared_markers:
            kf.drop(
                f"only {shared_markers} marker shared with the reference (need {opts.min_shared_markers}: "
                f"one marker leaves the rotation poorly determined)"
            )
            results.append(kf)
            continue
        if len(P) < opts.min_shared_corners:
            seen = sorted(obs[pos]) or "none"
            kf.drop(
                f"only {len(P)} marker corner(s) shared with the reference (need {opts.min_shared_corners}; "
                f"markers seen here: {seen}, in the reference: {sorted(obs[ref])})"
            )
            results.append(kf)
            continue
        try:
            T = kabsch(P, Q)
        except InputError as exc:
            kf.drop(f"marker corners do not determine a pose ({exc})")
            results.append(kf)
            continue
        kf.T_reference_keyframe = T
        kf.rmse_m = float(np.sqrt(np.mean(np.sum((apply(T, P) - Q) ** 2, axis=1))))
        kf.fitness = len(P) / max(1, n_ref_corners)
        results.append(kf)
    return RegistrationResult(results, {"markers": time.perf_counter() - t0})


def register(
    capture: Capture,
    keyframes: Sequence[int],
    method: str,
    *,
    odometry: OdometryOptions | None = None,
    markers: MarkerOptions | None = None,
    masks: dict[int, np.ndarray] | None = None,
    progress: ProgressFn | None = None,
) -> RegistrationResult:
    """Dispatch on ``method`` ∈ :data:`REGISTRATION_METHODS`."""
    from .determinism import run_pinned

    if method == "odometry":
        return register_odometry(capture, keyframes, options=odometry, masks=masks, progress=progress)
    if method == "markers":  # as under the process-wide pin (determinism.run_pinned)
        return run_pinned(register_markers, capture, keyframes, options=markers, progress=progress)
    raise InputError(f"registration method {method!r}: expected one of {', '.join(REGISTRATION_METHODS)}")
