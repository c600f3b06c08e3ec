"""The parameters of the two registration methods: :class:`OdometryOptions` and :class:`MarkerOptions`."""

from __future__ import annotations

from dataclasses import dataclass

from ..markers import MARKER_DICTIONARY


@dataclass(frozen=True)
class OdometryOptions:
    """Parameters of tracked RGB-D odometry (see the package docstring for the measured choices).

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
