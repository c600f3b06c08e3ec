"""Registration by tracked RGB-D odometry and a pose graph of keyframe pairs (:func:`register_odometry`)."""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence

import numpy as np

from ..errors import InputError
from ..progress import ProgressFn
from ..types import CameraIntrinsics, Capture, invert_rigid
from .geometry import _max_displacement_m, _mean_shift_m, _sample_points, rotation_angle_rad
from .graph import GraphEdge, _chain_poses, _components, _prune_and_optimise, _Region, _region_residual
from .options import OdometryOptions
from .results import KeyframeResult, RegistrationResult
from .tracking import _Odometry, _one_thread, _track, _tracking_chain

log = logging.getLogger(__package__)  # the package's one logger, "woundview.registration"


def register_odometry(
    capture: Capture,
    keyframes: Sequence[int],
    *,
    options: OdometryOptions | None = None,
    masks: dict[int, np.ndarray] | None = None,
    progress: ProgressFn | None = None,
) -> RegistrationResult:
    """Place ``keyframes`` (frame positions, the reference first) by tracked odometry and a pose graph (below)."""
    from .._o3d import open3d
    from ..determinism import run_pinned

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
    3. Optimise the graph of accepted pairs (Levenberg–Marquardt in numpy, ``graph._optimise``; the reference
       fixed), then drop the pair that disagrees most with the optimised poses while one disagrees by more
       than ``graph_max_error_m`` over its wound region, and optimise again.
    4. A keyframe linked to the reference by accepted pairs is kept at its optimised pose; one that is not
       (no pair converged, every pair disagreed, or tracking was lost) is dropped with the reason.
    """
    from ..keyframes import wound_region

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


def _dilated(region: np.ndarray, opts: OdometryOptions) -> np.ndarray:
    """The wound region grown by ``region_margin_px`` (the skin just around the wound constrains it too)."""
    import cv2

    k = 2 * int(opts.region_margin_px) + 1
    return cv2.dilate(region.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))).astype(bool)
