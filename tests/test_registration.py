"""Registration: Kabsch against a slow obvious version, odometry on real frames, markers and their failures."""

from __future__ import annotations

import numpy as np
import pytest
from _measure_shapes import random_rotation
from hypothesis import given, settings
from hypothesis import strategies as st

from woundview.errors import InputError, ReconstructionError
from woundview.registration import (
    REGISTRATION_METHODS,
    MarkerOptions,
    OdometryOptions,
    kabsch,
    register,
    register_markers,
    register_odometry,
)
from woundview.sources import read_capture
from woundview.types import Pose, apply


def slow_best_rotation_cost(P, Q, R_candidates):
    """The obvious definition: the rigid transform with the least summed squared error, by search."""
    best = None
    for R in R_candidates:
        t = Q.mean(axis=0) - R @ P.mean(axis=0)  # for a fixed R the optimal t matches the centroids
        cost = np.sum((P @ R.T + t - Q) ** 2)
        best = cost if best is None else min(best, cost)
    return best


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(3, 30), st.floats(0.0, 0.002))
def test_kabsch_recovers_a_random_rigid_motion(seed, n, noise):
    rng = np.random.default_rng(seed)
    P = rng.uniform(-0.05, 0.05, (n, 3))
    T = np.eye(4)
    T[:3, :3] = random_rotation(rng)
    T[:3, 3] = rng.uniform(-0.2, 0.2, 3)
    Q = apply(T, P) + rng.normal(0, noise, P.shape)
    E = kabsch(P, Q)
    Pose(E)  # a rigid transform: orthonormal, det +1
    if noise == 0:
        np.testing.assert_allclose(E, T, atol=1e-9)
    # never worse than the truth, and than any perturbed rotation (the slow obvious version)
    cost = np.sum((apply(E, P) - Q) ** 2)
    cands = [T[:3, :3]] + [E[:3, :3] @ _small_rotation(rng, 0.01) for _ in range(30)]
    assert cost <= slow_best_rotation_cost(P, Q, cands) + 1e-12


def _small_rotation(rng, angle):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def test_kabsch_weights_and_bad_input():
    rng = np.random.default_rng(1)
    P = rng.uniform(-1, 1, (10, 3))
    T = np.eye(4)
    T[:3, :3] = random_rotation(rng)
    Q = apply(T, P)
    Q[0] += 5.0  # an outlier with zero weight is ignored
    w = np.ones(10)
    w[0] = 0
    np.testing.assert_allclose(kabsch(P, Q, w), T, atol=1e-9)
    with pytest.raises(InputError, match="at least 3"):
        kabsch(P[:2], Q[:2])
    with pytest.raises(InputError, match="same shape"):
        kabsch(P, Q[:5])
    line = np.c_[np.linspace(0, 1, 5), np.zeros(5), np.zeros(5)]
    with pytest.raises(InputError, match="collinear"):
        kabsch(line, line)


@pytest.fixture(scope="module")
def phantom_reg(phantom_pis4_loaded):
    """The pis4 phantom with four spread frames that show both markers (the reference first)."""
    from woundview.registration import detect_markers

    cap = phantom_pis4_loaded["capture"]
    seen = {i: set(detect_markers(f, cap.intrinsics)) for i, f in enumerate(cap.frames)}
    both = [i for i, s in seen.items() if len(s) >= 2]
    assert 0 in both, "the phantom's first frame should show both markers"
    picks = [0] + [both[int(round(x))] for x in np.linspace(0, len(both) - 1, 4)[1:]]
    return {
        **phantom_pis4_loaded,
        "marker_frames": picks,
        "frames_without_markers": [i for i, s in seen.items() if not s],
    }


def _read_redwood_log(path):
    lines = [s for s in path.read_text().splitlines() if s.strip()]
    return [np.array([[float(v) for v in lines[i + k].split()] for k in range(1, 5)]) for i in range(0, len(lines), 5)]


def test_odometry_on_open3d_rgbd_matches_its_reference_poses(open3d_rgbd):
    cap = read_capture(open3d_rgbd)
    ref = _read_redwood_log(open3d_rgbd / "trajectory.log")
    res = register_odometry(cap, [0, 2, 4])
    assert [k.index for k in res.keyframes] == [0, 2, 4]
    np.testing.assert_array_equal(res.keyframes[0].T_reference_keyframe, np.eye(4))
    for k in res.keyframes[1:]:
        assert k.kept, k.reason
        T_true = np.linalg.inv(ref[0]) @ ref[k.index]
        # the two pose files of this data set disagree by 2-3 % of the motion: a few millimetres
        assert np.linalg.norm(k.T_reference_keyframe[:3, 3] - T_true[:3, 3]) < 0.004
        R_err = k.T_reference_keyframe[:3, :3].T @ T_true[:3, :3]
        assert np.degrees(np.arccos(np.clip((np.trace(R_err) - 1) / 2, -1, 1))) < 0.5
        assert 0.5 < k.fitness <= 1.0 and 0 <= k.rmse_m < 0.005
    assert res.tracked_frames == [0, 1, 2, 3, 4]


def test_markers_absent_in_the_reference_is_a_clear_error(open3d_rgbd):
    cap = read_capture(open3d_rgbd)
    with pytest.raises(ReconstructionError, match="no DICT_4X4_50 ArUco marker found in the reference frame 0"):
        register_markers(cap, [0, 2, 4])


def test_unknown_methods_and_dictionaries_are_rejected(open3d_rgbd):
    cap = read_capture(open3d_rgbd, max_frames=2)
    with pytest.raises(InputError, match="expected one of odometry, markers"):
        register(cap, [0, 1], "icp")
    with pytest.raises(InputError, match="not an OpenCV ArUco dictionary"):
        register_markers(cap, [0, 1], options=MarkerOptions(dictionary="DICT_9X9_7"))


def test_a_tracking_jump_is_bridged_or_drops_the_keyframes_beyond_it(open3d_rgbd, livingroom60):
    """Foreign frames in the middle of a sweep: one is bridged over; more than max_skip lose the tracking."""
    from woundview.types import Capture, RGBDFrame

    base = read_capture(open3d_rgbd)
    other = read_capture(livingroom60, max_frames=1).frames[0]
    far = RGBDFrame(
        np.ascontiguousarray(other.color[::-1, ::-1]), np.ascontiguousarray(other.depth_m[::-1, ::-1]), index=0
    )

    def with_foreign(positions):
        frames = []
        for i, f in enumerate(base.frames):
            src = far if i in positions else f
            frames.append(RGBDFrame(src.color, src.depth_m, index=i))
        return Capture(frames, base.intrinsics)

    opts = OdometryOptions(track_scale=0.5, max_skip=1)
    one = register_odometry(with_foreign({2}), [0, 1, 3, 4], options=opts)
    assert all(k.kept for k in one.keyframes), [k.reason for k in one.keyframes]
    lost = register_odometry(with_foreign({2, 3}), [0, 1, 4], options=opts)
    kept = {k.index: k for k in lost.keyframes}
    assert kept[1].kept and not kept[4].kept
    assert "tracking lost between frames" in kept[4].reason
    assert lost.warnings and "tracking lost" in lost.warnings[0]


@pytest.mark.parametrize("method", REGISTRATION_METHODS)
def test_every_registration_method_meets_the_same_contract(method, phantom_reg):
    cap, positions = phantom_reg["capture"], phantom_reg["marker_frames"]
    res = register(cap, positions, method)
    assert [k.index for k in res.keyframes] == [cap.frames[p].index for p in positions]
    ref = res.keyframes[0]
    assert ref.kept and ref.fitness == 1.0 and ref.rmse_m == 0.0
    np.testing.assert_array_equal(ref.T_reference_keyframe, np.eye(4))
    for k in res.keyframes:
        assert k.method == method
        if k.kept:
            Pose(k.T_reference_keyframe)
            assert 0.0 < k.fitness <= 1.0 and k.rmse_m >= 0.0
            assert k.reason is None
        else:
            assert isinstance(k.reason, str) and k.reason
        d = k.to_dict()
        assert set(d) >= {"index", "kept", "reason", "fitness", "rmse_m", "T_reference_keyframe"}
    assert sum(k.kept for k in res.keyframes) >= 3


def test_markers_seen_in_one_frame_only_drop_that_keyframe(phantom_reg):
    cap = phantom_reg["capture"]
    none = phantom_reg["frames_without_markers"]
    if not none:
        pytest.skip("every frame of this phantom shows a marker")
    res = register_markers(cap, [0, none[0]])
    k = res.keyframes[1]
    assert not k.kept and "marker corner(s) shared with the reference" in k.reason
    from woundview.pipeline.reconstruct import ReconstructConfig, run_reconstruction

    with pytest.raises(ReconstructionError, match="only 1 of 2 keyframes could be registered"):
        run_reconstruction(cap, ReconstructConfig(frame_ids=(0, none[0]), registration="markers"))


# --------------------------------------------------------------------------- the pose graph over keyframe pairs


def _rigid(rng, angle_deg, shift_m):
    T = np.eye(4)
    rng.normal(size=3)  # drawn and unused: keeps the poses of the seeds the tests were written on
    T[:3, :3] = _small_rotation(rng, np.radians(angle_deg)) if angle_deg else np.eye(3)
    T[:3, 3] = rng.normal(size=3) / np.sqrt(3) * shift_m
    return T


class _Points:  # what the graph reads of a keyframe's wound region
    def __init__(self, points):
        self.points = points


def _graph_case(rng, n=4):
    """True T_reference_keyframe of n keyframes 0.45 m above a 40 mm patch, and that patch in each camera."""
    from woundview.types import invert_rigid

    T_true = {0: np.eye(4)}
    for k in range(1, n):
        T_true[k] = _rigid(rng, 25.0 * k, 0.05 * k)
    patch = np.c_[rng.uniform(-0.02, 0.02, (200, 2)), 0.45 + rng.normal(0, 0.003, 200)]
    regions = {k: _Points(apply(invert_rigid(T_true[k]), patch)) for k in T_true}
    return T_true, regions


def _edge(T_true, s, t, error=None):
    from woundview.registration import GraphEdge
    from woundview.types import invert_rigid

    T = invert_rigid(T_true[t]) @ T_true[s]
    if error is not None:
        T = T @ error
    e = GraphEdge(s, t, 0.0, "tracking", T, fitness=0.6, rmse_m=0.001)
    e.accepted = True
    return e


def test_the_graph_prunes_the_pair_that_disagrees_and_keeps_every_keyframe_right():
    from woundview.evaluation import pose_displacement_m
    from woundview.registration.graph import _prune_and_optimise

    rng = np.random.default_rng(3)
    T_true, regions = _graph_case(rng)
    wrong = _rigid(rng, 4.5, 0.024)  # the kept-but-wrong refinement: 24 mm / 4.5°
    edges = [_edge(T_true, s, t) for s, t in [(1, 0), (2, 1), (3, 2), (2, 0), (3, 1)]]
    edges.append(_edge(T_true, 3, 0, error=wrong))
    poses, _ = _prune_and_optimise([0, 1, 2, 3], 0, edges, regions, OdometryOptions())
    assert sorted(poses) == [0, 1, 2, 3]
    bad = edges[-1]
    assert not bad.accepted and "disagrees with the other pairs" in bad.reason
    assert all(e.accepted for e in edges[:-1])
    for k, T in poses.items():  # the consistent pairs are exact: the optimised poses are too
        assert pose_displacement_m(T, T_true[k], apply(T_true[k], regions[k].points)) < 1e-6


def test_a_keyframe_whose_pairs_all_disagree_is_dropped_not_kept():
    from woundview.registration.graph import _prune_and_optimise

    rng = np.random.default_rng(5)
    T_true, regions = _graph_case(rng)
    edges = [_edge(T_true, 1, 0), _edge(T_true, 2, 1), _edge(T_true, 2, 0)]
    # keyframe 3: two pairs, each wrong in its own way (refinements that jumped to different minima)
    edges += [_edge(T_true, 3, 0, error=_rigid(rng, 2.0, 0.01)), _edge(T_true, 3, 1, error=_rigid(rng, 3.0, 0.02))]
    for e in edges[3:]:  # as the refinements reported them: each moved far from its prediction
        e.shift_m, e.rotation_deg = 0.015, 2.5
    poses, _ = _prune_and_optimise([0, 1, 2, 3], 0, edges, regions, OdometryOptions())
    # one is pruned as the worse; the other is then the only link, unchecked, and moved too far to be trusted
    assert sorted(poses) == [0, 1, 2]
    assert [e.accepted for e in edges] == [True, True, True, False, False]
    assert any("disagrees with the other pairs" in e.reason for e in edges[3:])
    assert any("the only link between its keyframes" in e.reason for e in edges[3:])


def test_view_score_prefers_the_frontal_view():
    from woundview.keyframes import view_score
    from woundview.types import CameraIntrinsics, RGBDFrame

    K = CameraIntrinsics(160, 120, 150.0, 150.0, 79.5, 59.5)
    v, u = np.mgrid[:120, :160]
    scores = []
    for tilt_deg in (0.0, 20.0, 45.0):
        # a plane through (0, 0, 0.45) tilted about the camera's y axis: z = 0.45 + tan(tilt) x
        ray_x = (u - K.cx) / K.fx
        z = 0.45 / (1 - np.tan(np.radians(tilt_deg)) * ray_x)
        f = RGBDFrame(np.zeros((120, 160, 3), np.uint8), z.astype(np.float32), index=0)
        scores.append(view_score(f, K, None)[0])
    assert scores[0] == pytest.approx(1.0, abs=1e-3)
    assert scores[0] > scores[1] > scores[2]
    assert scores[2] == pytest.approx(np.cos(np.radians(45.0)), abs=0.02)
    mask = np.zeros((120, 160), bool)
    mask[50:70, 0:30] = True  # the wound cut by the image's left border
    f = RGBDFrame(np.zeros((120, 160, 3), np.uint8), np.full((120, 160), 0.45, np.float32), index=0)
    s, why = view_score(f, K, {0: mask})
    c = K.backproject(np.array([14.5]), np.array([59.5]), np.array([0.45]))[0]  # the region's centroid
    assert s == pytest.approx(0.5 * c[2] / np.linalg.norm(c), abs=2e-3) and "border" in why  # halved: cut
    assert view_score(f, K, {0: np.zeros_like(mask)})[0] == 0.0


def test_a_keyframe_bridged_over_by_tracking_is_a_segment_of_its_own_with_its_reason():
    """Tracking that bridges over a failed step leaves the frames it skipped without a pose; a keyframe among them
    gets its own segment and the break that says why (before: an internal KeyError in measure)."""
    import numpy as np

    from woundview.registration import OdometryOptions
    from woundview.registration.tracking import _track

    class Odo:  # every step is a small good one, except any step onto frame 4
        def solve(self, source, target, init):
            if source == 4:
                return np.eye(4), 0.0, float("inf")  # no correspondences: fitness 0
            T = np.eye(4)
            T[0, 3] = 0.001 * (source - target)
            return T, 0.9, 1e-4

        def forget(self, frame):
            pass

    opts = OdometryOptions()
    assert opts.max_skip >= 1
    poses, breaks = _track(Odo(), list(range(8)), opts, None, keyframes={0, 4, 7})
    assert set(poses) == set(range(8))  # the bridged-over keyframe 4 has one too
    seg = {k: s for k, (_, s) in poses.items()}
    assert seg[4] not in {seg[k] for k in range(8) if k != 4}  # its own segment
    assert seg[0] == seg[3] == seg[5] == seg[7]  # the chain goes on over it
    assert [b for b in breaks if b[0] == b[1]] == [(4, 4, breaks[0][2])]
    assert "its own tracking step failed (fitness 0.00 < 0.3)" in breaks[0][2]
    # without keyframes to keep, the skipped frame simply has no pose (frames between keyframes need none)
    poses2, breaks2 = _track(Odo(), list(range(8)), opts, None)
    assert 4 not in poses2 and breaks2 == []
