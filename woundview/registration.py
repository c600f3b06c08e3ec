"""Registration of keyframes to the reference keyframe: RGB-D odometry and ArUco markers.

Both methods return one :class:`KeyframeResult` per keyframe, the reference
first (identity).  A keyframe that did not converge, whose tracking jumped or
that shares too few marker corners with the reference is *kept in the list*
with ``kept=False`` and a ``reason``, and a warning is logged: it is never
silently used.

RGB-D odometry (Park et al. 2017, Open3D's tensor implementation).  Aligning
keyframes directly fails on a hand-held arc (evenly spaced views are up to 60°
apart), so we track through consecutive frames at reduced resolution, with a
stride when frames are many, using the previous step as the motion prediction,
then refine each keyframe against the reference at full resolution starting
from its tracked pose.  Measured on 2 shared cores (``shared/docs/libraries.md``):
tensor hybrid odometry ≈ 47 ms (default iterations) to ≈ 140 ms ((30, 20, 10))
a 640×480 pair, the legacy one ≈ 300 ms; (10, 5, 3) iterations diverge on
some 5–9° steps, (30, 20, 10) converge on all.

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

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from .errors import InputError, ReconstructionError
from .types import CameraIntrinsics, Capture, RGBDFrame, apply, invert_rigid

log = logging.getLogger(__name__)

ProgressFn = Callable[[str, float], None]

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

REGISTRATION_METHODS = ("odometry", "markers")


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
    track_iterations: iterations per pyramid level (coarse to fine order as Open3D lists them: finest first).
    track_max_pairs: at most this many tracking steps; more frames than that are tracked with a stride.
    refine_scale, refine_iterations: the keyframe-to-reference refinement (full resolution by default;
        (20, 10, 5) iterations stop short on open3d-rgbd — frame 4 4.4 mm off its reference pose against
        1.6 mm with (30, 20, 10) — from a quarter-resolution track).
    depth_max_m: depth beyond this is ignored by odometry.
    depth_outlier_trunc_m, depth_huber_delta_m, intensity_huber_delta: Open3D's odometry loss parameters.
    min_track_fitness: a tracking step with fewer corresponding pixels than this fraction has failed.
    max_step_translation_m, max_step_rotation_deg: a tracking step larger than this is a jump.
    max_skip: on a failed step, try bridging over up to this many frames before declaring tracking lost.
    min_refine_fitness: a refinement with a lower fitness has not converged: the keyframe is dropped.
    max_refine_shift, max_refine_rotation_deg: a refinement that moves the keyframe's points further
        from their tracked place than this fraction of their median depth (or rotates it more than this)
        jumped to another minimum: the keyframe is dropped.  Quarter-resolution tracking is 4–6 mm off at
        0.46 m on the phantoms (≈ 1 %) and 13 mm at 2–3 m on open3d-rgbd (≈ 0.6 %).
    """

    track_scale: float = 0.25
    track_iterations: tuple[int, ...] = (20, 10, 5)
    track_max_pairs: int = 40
    refine_scale: float = 1.0
    refine_iterations: tuple[int, ...] = (30, 20, 10)
    depth_max_m: float = 3.0
    depth_outlier_trunc_m: float = 0.07
    depth_huber_delta_m: float = 0.05
    intensity_huber_delta: float = 0.1
    min_track_fitness: float = 0.3
    max_step_translation_m: float = 0.15
    max_step_rotation_deg: float = 20.0
    max_skip: int = 2
    min_refine_fitness: float = 0.2
    max_refine_shift: float = 0.04
    max_refine_rotation_deg: float = 5.0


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

    dictionary: str = "DICT_4X4_50"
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


class _Odometry:
    """Open3D tensor images of frames at one scale, built once per frame, and the pair solver."""

    def __init__(self, capture: Capture, scale: float, iterations: Sequence[int], opts: OdometryOptions) -> None:
        from ._o3d import open3d

        self.o3d = open3d()
        od = self.o3d.t.pipelines.odometry
        self.capture = capture
        self.scale = scale
        self.intr = capture.intrinsics if scale == 1.0 else capture.intrinsics.scaled(scale)
        self.K = self.o3d.core.Tensor(self.intr.K)
        self.criteria = [od.OdometryConvergenceCriteria(int(n)) for n in iterations]
        self.params = od.OdometryLossParams(opts.depth_outlier_trunc_m, opts.depth_huber_delta_m,
                                            opts.intensity_huber_delta)
        self.depth_max = opts.depth_max_m
        self._cache: dict[int, object] = {}
        self._levels = len(self.criteria)

    def image(self, pos: int):
        img = self._cache.get(pos)
        if img is None:
            import cv2

            f = self.capture.frames[pos]
            color, depth = f.color, f.depth_m
            if self.scale != 1.0:
                size = (self.intr.width, self.intr.height)
                color = cv2.resize(color, size, interpolation=cv2.INTER_AREA)
                depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
            from .determinism import blind_left_border

            depth = blind_left_border(depth, self._levels)  # bit-identical poses (see determinism.py)
            Image = self.o3d.t.geometry.Image
            img = self.o3d.t.geometry.RGBDImage(Image(np.ascontiguousarray(color)),
                                                 Image(np.ascontiguousarray(depth, dtype=np.float32)))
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
        utility = self.o3d.utility
        threads = utility.get_max_threads()
        utility.set_max_threads(1)
        try:
            r = od.rgbd_odometry_multi_scale(source_img, target_img, self.K,
                                             self.o3d.core.Tensor(np.asarray(init_T_target_source, float)),
                                             1.0, self.depth_max, self.criteria, od.Method.Hybrid, self.params)
        finally:
            utility.set_max_threads(threads)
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


def _track(odo: _Odometry, chain: list[int], opts: OdometryOptions,
           progress: ProgressFn | None) -> tuple[dict[int, tuple[np.ndarray, int]], list[tuple[int, int, str]]]:
    """Per chain frame (``T_segmentstart_frame``, segment number), and the breaks between segments.

    Each step tracks frame b against the last good frame a (source b, target a)
    from a constant-velocity prediction; a failed step is retried from the
    identity and then bridged over up to ``max_skip`` frames.  Frames that
    cannot be linked start a new segment: the returned poses are per segment
    (``T_segmentstart_frame``) and ``breaks`` lists (a, b, why).
    """
    poses: dict[int, np.ndarray] = {chain[0]: np.eye(4)}
    segment_of: dict[int, int] = {chain[0]: 0}
    breaks: list[tuple[int, int, str]] = []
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
                poses[b] = poses[a] @ T
                segment_of[b] = seg
                velocity = T
                odo.forget(a)
                i = j
                linked = True
                break
            log.info("tracking step %d -> %d failed: %s", a, b, why)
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


def register_odometry(capture: Capture, keyframes: Sequence[int], *, options: OdometryOptions | None = None,
                      progress: ProgressFn | None = None) -> RegistrationResult:
    """Place ``keyframes`` (frame positions, the reference first) by tracked and refined RGB-D odometry."""
    opts = options or OdometryOptions()
    keyframes = list(keyframes)
    if not keyframes:
        raise InputError("register_odometry: no keyframes given")
    ref = keyframes[0]
    t0 = time.perf_counter()
    chain = _tracking_chain(keyframes, opts.track_max_pairs)
    tracker = _Odometry(capture, opts.track_scale, opts.track_iterations, opts)
    poses, breaks = _track(tracker, chain, opts, progress)
    t1 = time.perf_counter()

    ref_pose, ref_seg = poses[ref]
    T_ref_first = invert_rigid(ref_pose)
    refiner = _Odometry(capture, opts.refine_scale, opts.refine_iterations, opts)
    results: list[KeyframeResult] = []
    for n_kf, pos in enumerate(keyframes):
        idx = capture.frames[pos].index
        if pos == ref:
            results.append(KeyframeResult(idx, np.eye(4), fitness=1.0, rmse_m=0.0, method="odometry",
                                          T_reference_keyframe_tracked=np.eye(4)))
            continue
        T_first_kf, seg = poses[pos]
        if seg != ref_seg:
            a, b, why = next(((a, b, w) for a, b, w in breaks if min(a, b) >= min(pos, ref) and max(a, b) <= max(pos, ref)),
                             breaks[0])
            kf = KeyframeResult(idx, np.full((4, 4), np.nan), method="odometry")
            kf.drop(f"tracking lost between frames {capture.frames[a].index} and {capture.frames[b].index} ({why})")
            results.append(kf)
            continue
        T_tracked = T_ref_first @ T_first_kf
        T, fit, rmse = refiner.solve(pos, ref, T_tracked)
        kf = KeyframeResult(idx, T, fitness=fit, rmse_m=rmse, method="odometry", T_reference_keyframe_tracked=T_tracked)
        pts = _sample_points(capture.frames[pos], capture.intrinsics, depth_max_m=opts.depth_max_m)
        shift_limit_m = 0.0
        if len(pts):
            kf.refine_shift_m = _mean_shift_m(T, T_tracked, pts)
            shift_limit_m = opts.max_refine_shift * float(np.median(pts[:, 2]))
        kf.refine_rotation_deg = math.degrees(rotation_angle_rad(invert_rigid(T_tracked) @ T))
        if fit < opts.min_refine_fitness:
            kf.drop(f"odometry refinement against the reference did not converge (fitness {fit:.2f} < "
                    f"{opts.min_refine_fitness})")
        elif (kf.refine_shift_m or 0.0) > shift_limit_m or kf.refine_rotation_deg > opts.max_refine_rotation_deg:
            kf.drop(f"refinement jumped {1000 * (kf.refine_shift_m or 0):.1f} mm / {kf.refine_rotation_deg:.1f}° from "
                    f"the tracked pose (limits {1000 * shift_limit_m:.0f} mm / "
                    f"{opts.max_refine_rotation_deg:.0f}°): tracking or refinement is wrong")
        results.append(kf)
        if progress:
            progress("refining keyframes", (n_kf + 1) / len(keyframes))
    t2 = time.perf_counter()
    warnings = [f"tracking lost between frames {capture.frames[a].index} and {capture.frames[b].index}: {w}"
                for a, b, w in breaks]
    return RegistrationResult(results, {"tracking": t1 - t0, "refinement": t2 - t1},
                              tracked_frames=[capture.frames[p].index for p in chain], warnings=warnings)


# --------------------------------------------------------------------------- markers


@dataclass
class MarkerObservation:
    """One marker seen in one frame: its id, 2D corners (4, 2) in pixels, 3D corners (4, 3) in metres (NaN if unknown)."""

    marker_id: int
    corners_px: np.ndarray
    corners_m: np.ndarray
    side_m: float | None  # mean of the four sides measured in 3D


def _aruco_detector(dictionary: str):
    import cv2

    name = dictionary if dictionary.startswith("DICT_") else f"DICT_{dictionary}"
    if not hasattr(cv2.aruco, name):
        raise InputError(f"marker dictionary {dictionary!r}: not an OpenCV ArUco dictionary "
                         f"(expected a name like DICT_4X4_50)")
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)), params)


def _marker_plane_corners(frame: RGBDFrame, intr: CameraIntrinsics, corners: np.ndarray, inlier_m: float,
                          region_scale: float = 1.0) -> np.ndarray:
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


def detect_markers(frame: RGBDFrame, intr: CameraIntrinsics, options: MarkerOptions | None = None,
                   detector=None) -> dict[int, MarkerObservation]:
    """ArUco markers in one frame with their corners lifted to 3D, keyed by marker id.

    A marker seen twice in one frame is ambiguous and left out.
    """
    import cv2

    opts = options or MarkerOptions()
    det = detector or _aruco_detector(opts.dictionary)
    gray = cv2.cvtColor(frame.color, cv2.COLOR_RGB2GRAY)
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


def register_markers(capture: Capture, keyframes: Sequence[int], *, options: MarkerOptions | None = None,
                     progress: ProgressFn | None = None) -> RegistrationResult:
    """Place ``keyframes`` (frame positions, the reference first) from ArUco marker corners."""
    opts = options or MarkerOptions()
    keyframes = list(keyframes)
    if not keyframes:
        raise InputError("register_markers: no keyframes given")
    t0 = time.perf_counter()
    det = _aruco_detector(opts.dictionary)
    intr = capture.intrinsics
    obs = {}
    for n, pos in enumerate(keyframes):
        obs[pos] = detect_markers(capture.frames[pos], intr, opts, det)
        if progress:
            progress("detecting markers", (n + 1) / len(keyframes))
    ref = keyframes[0]
    ref_idx = capture.frames[ref].index
    if not obs[ref]:
        raise ReconstructionError(f"no {opts.dictionary} ArUco marker found in the reference frame {ref_idx}: "
                                  f"use --registration odometry or put the markers in view")
    results: list[KeyframeResult] = []
    n_ref_corners = sum(int(np.isfinite(o.corners_m).all(axis=1).sum()) for o in obs[ref].values())
    for pos in keyframes:
        idx = capture.frames[pos].index
        sides = {m: o.side_m for m, o in obs[pos].items() if o.side_m is not None}
        kf = KeyframeResult(idx, np.eye(4) if pos == ref else np.full((4, 4), np.nan), method="markers",
                            marker_sides_m=sides)
        for m, s in sides.items():
            if abs(s - opts.side_m) > opts.side_tolerance * opts.side_m:
                kf.warn(f"marker {m} measures {1000 * s:.1f} mm in 3D, expected {1000 * opts.side_m:.1f} mm "
                        f"(off by more than {100 * opts.side_tolerance:.0f} %: bad depth or intrinsics)")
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
            kf.drop(f"only {shared_markers} marker shared with the reference (need {opts.min_shared_markers}: "
                    f"one marker leaves the rotation poorly determined)")
            results.append(kf)
            continue
        if len(P) < opts.min_shared_corners:
            seen = sorted(obs[pos]) or "none"
            kf.drop(f"only {len(P)} marker corner(s) shared with the reference (need {opts.min_shared_corners}; "
                    f"markers seen here: {seen}, in the reference: {sorted(obs[ref])})")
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


def register(capture: Capture, keyframes: Sequence[int], method: str, *, odometry: OdometryOptions | None = None,
             markers: MarkerOptions | None = None, progress: ProgressFn | None = None) -> RegistrationResult:
    """Dispatch on ``method`` ∈ :data:`REGISTRATION_METHODS`."""
    if method == "odometry":
        return register_odometry(capture, keyframes, options=odometry, progress=progress)
    if method == "markers":
        return register_markers(capture, keyframes, options=markers, progress=progress)
    raise InputError(f"registration method {method!r}: expected one of {', '.join(REGISTRATION_METHODS)}")
