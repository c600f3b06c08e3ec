"""The reconstruction pipeline on the phantom against its ground truth, its files, its CLI and its bad inputs."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from woundview.errors import InputError, ReconstructionError
from woundview.evaluation import evaluate_surface, pose_displacement_m
from woundview.io import read_poses
from woundview.meshing import MESHERS, mesh_points
from woundview.pipeline.reconstruct import ReconstructConfig, Reconstruction, run_reconstruction
from woundview.types import Capture, RGBDFrame, invert_rigid


def _gt_in_reference(gt, reference_frame):
    T_ref_world = invert_rigid(gt.T_world_camera[reference_frame])
    return gt.surface.transformed(T_ref_world, "ref"), gt.wound_bed.transformed(T_ref_world, "ref")


@pytest.fixture(scope="module")
def odometry_run(phantom_pis4_loaded):
    d = phantom_pis4_loaded
    return run_reconstruction(d["capture"], ReconstructConfig(), masks=d["masks"])


def test_phantom_odometry_bspline_meets_the_accuracy_targets(odometry_run, phantom_pis4_loaded):
    rec, gt = odometry_run, phantom_pis4_loaded["gt"]
    assert isinstance(rec, Reconstruction) and rec.reference_frame == 0
    assert [k.index for k in rec.keyframes] == [0, 13, 26, 39]
    surf, bed = _gt_in_reference(gt, rec.reference_frame)
    kept = rec.kept
    assert len(kept) >= 3, [k.reason for k in rec.keyframes]
    for k in kept:
        T_true = invert_rigid(gt.T_world_camera[0]) @ gt.T_world_camera[k.index]
        assert pose_displacement_m(k.T_reference_keyframe, T_true, bed.vertices_m) <= 0.0003
    ev = evaluate_surface(rec.mesh, surf, bed, icp=False)["raw"]
    # the targets, raw (no ICP): AD <= 0.25 mm, HD90 <= 0.7 mm
    assert ev.ad_mm <= 0.25 and ev.hd90_mm <= 0.7, ev
    assert ev.nc > 0.95
    # the B-spline residual is the depth noise, not more (D435-like sigma about 0.9 mm at 0.46 m)
    assert 0.0003 < rec.fit_residual_m < 0.0012


def test_reconstruction_is_deterministic(odometry_run, phantom_pis4_loaded):
    # the same capture twice in one process: the same poses and the same mesh, bit for bit (Open3D's tensor
    # odometry sums in thread order unless it runs on one thread)
    d = phantom_pis4_loaded
    again = run_reconstruction(d["capture"], ReconstructConfig(), masks=d["masks"])
    for a, b in zip(odometry_run.keyframes, again.keyframes):
        np.testing.assert_array_equal(a.T_reference_keyframe, b.T_reference_keyframe)
    np.testing.assert_array_equal(odometry_run.cloud.points_m, again.cloud.points_m)
    np.testing.assert_array_equal(odometry_run.mesh.vertices_m, again.mesh.vertices_m)
    np.testing.assert_array_equal(odometry_run.mesh.faces, again.mesh.faces)
    np.testing.assert_array_equal(odometry_run.mesh.vertex_colors, again.mesh.vertex_colors)


def test_reconstruction_files(odometry_run, tmp_path):
    rec = odometry_run
    out = rec.write(tmp_path / "r")
    poses = read_poses(out / "poses.txt")
    assert [i for i, _ in poses] == [k.index for k in rec.kept]
    np.testing.assert_array_equal(poses[0][1], np.eye(4))
    for (_i, T), k in zip(poses, rec.kept):
        np.testing.assert_allclose(T, k.T_reference_keyframe, atol=1e-8)
    d = json.loads((out / "reconstruction.json").read_text())
    assert d["reference_frame"] == 0
    assert {k["index"] for k in d["keyframes"]} == {0, 13, 26, 39}
    assert all({"kept", "reason", "fitness", "rmse_m"} <= set(k) for k in d["keyframes"])
    assert {"keyframes", "registration", "fusion", "meshing", "total"} <= set(d["timings_s"])
    from woundview.types import Mesh

    m = Mesh.load_ply(out / "mesh.ply")
    assert m.n_faces == rec.mesh.n_faces and m.vertex_colors is not None
    np.testing.assert_allclose(m.vertices_m, rec.mesh.vertices_m, atol=1e-6)


@pytest.mark.parametrize("method", MESHERS)
def test_every_mesher_on_the_phantom_cloud(method, odometry_run, phantom_pis4_loaded):
    """Same contract on real fused data: a coloured mesh in the reference frame, near the true surface."""
    rec = odometry_run
    surf, bed = _gt_in_reference(phantom_pis4_loaded["gt"], rec.reference_frame)
    res = mesh_points(rec.cloud.points_m, rec.cloud.colors, method)
    assert res.mesh.n_faces > 1000 and res.mesh.vertex_colors is not None
    ev = evaluate_surface(res.mesh, surf, bed, icp=False)["raw"]
    # a sanity bound for every mesher (the paper: 0.38-1.01 mm AD after ICP); the targets are the B-spline's
    assert ev.ad_mm < 1.5 and ev.hd90_mm < 3.0, (method, ev)


@pytest.fixture(scope="module")
def markers_run(phantom_pis4_loaded):
    from woundview.registration import detect_markers

    d = phantom_pis4_loaded
    cap = d["capture"]
    both = [i for i, f in enumerate(cap.frames) if len(detect_markers(f, cap.intrinsics)) >= 2]
    ids = tuple([0] + [both[int(round(x))] for x in np.linspace(0, len(both) - 1, 4)[1:]])
    rec = run_reconstruction(cap, ReconstructConfig(frame_ids=ids, registration="markers"), masks=d["masks"])
    surf, bed = _gt_in_reference(d["gt"], 0)
    return rec, bed, evaluate_surface(rec.mesh, surf, bed, icp=False)["raw"]


def test_phantom_markers_with_both_markers_in_view(markers_run, phantom_pis4_loaded):
    rec, bed, ev = markers_run
    gt = phantom_pis4_loaded["gt"]
    assert len(rec.kept) >= 3
    for k in rec.kept:
        T_true = invert_rigid(gt.T_world_camera[0]) @ gt.T_world_camera[k.index]
        assert pose_displacement_m(k.T_reference_keyframe, T_true, bed.vertices_m) <= 0.0003
        assert 0.0 < k.fitness <= 1.0 and k.rmse_m < 0.002
    assert ev.hd90_mm <= 0.7, ev


def test_phantom_markers_mean_distance_target(markers_run):
    # the target (missed by 0.001 mm with a uniform B-spline smoothness weight; met with the adaptive one)
    assert markers_run[2].ad_mm <= 0.25, markers_run[2]


def test_keyframes_for_markers_are_swapped_for_neighbours_that_share_two_markers(phantom_pis4_loaded):
    from woundview.keyframes import select_keyframes

    cap = phantom_pis4_loaded["capture"]
    asked = []

    def seen(p):  # both markers only in frames 2, 7, 12, ...; marker 0 alone elsewhere
        asked.append(p)
        return {0, 1} if p % 5 == 2 else {0}

    sel = select_keyframes(cap, 4, markers_seen=seen)
    # even spacing 0, 13, 26, 39 -> the nearest frame (later first) that shares two markers with the reference
    assert sel.positions == [2, 12, 27, 37], sel
    assert len(sel.substitutions) == 4 and "need 2" in sel.substitutions[0]
    assert select_keyframes(cap, 4).positions == [0, 13, 26, 39]  # no condition without markers_seen


def test_phantom_markers_with_default_keyframes(phantom_pis4_loaded):
    # the default evenly spaced keyframes see one marker at the sweep's ends: the selection swaps them for
    # neighbours that share both markers with the reference, so every keyframe is kept and placed within 0.3 mm
    d = phantom_pis4_loaded
    rec = run_reconstruction(d["capture"], ReconstructConfig(registration="markers"), masks=d["masks"])
    assert len(rec.kept) == 4, [k.reason for k in rec.keyframes]
    gt = d["gt"]
    surf, bed = _gt_in_reference(gt, rec.reference_frame)
    for k in rec.kept:
        T_true = invert_rigid(gt.T_world_camera[rec.reference_frame]) @ gt.T_world_camera[k.index]
        assert pose_displacement_m(k.T_reference_keyframe, T_true, bed.vertices_m) <= 0.0003
    ev = evaluate_surface(rec.mesh, surf, bed, icp=False)["raw"]
    assert ev.ad_mm <= 0.25 and ev.hd90_mm <= 0.7, ev


def test_cli_reconstruct_on_the_phantom(phantom_pis4_loaded, tmp_path):
    from woundview.cli import main

    path = phantom_pis4_loaded["path"]
    out = tmp_path / "cli"
    r = CliRunner().invoke(
        main,
        [
            "reconstruct",
            str(path),
            "--out",
            str(out),
            "--frame-ids",
            "0,20,39",
            "--mesher",
            "poisson",
            "--masks",
            str(path / "gt" / "masks"),
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["reference_frame"] == 0 and d["mesher"] == "poisson"
    assert [i for i, _ in read_poses(out / "poses.txt")] == d["kept_frames"]
    assert (out / "mesh.ply").is_file() and (out / "reconstruction.json").is_file()


@pytest.mark.parametrize(
    "args, code, text",
    [
        (["--keyframes", "3", "--frame-ids", "0,1"], 2, "either --keyframes or --frame-ids"),
        (["--frame-ids", "0,a"], 2, "comma-separated frame indices"),
        (["--frame-ids", "0,0"], 2, "each frame may be named once"),
        (["--mesher", "marching-cubes"], 2, "Invalid value for '--mesher'"),
        (["--keyframes", "9"], 1, "but 9 keyframes were asked for"),
        (["--frame-ids", "0,7"], 1, "not in this capture"),
        (["--registration", "markers"], 1, "no DICT_4X4_50 ArUco marker found"),
        (["--masks", "/nonexistent-masks"], 2, "not a folder"),
    ],
)
def test_cli_bad_inputs(open3d_rgbd, tmp_path, args, code, text):
    from woundview.cli import main

    r = CliRunner().invoke(main, ["reconstruct", str(open3d_rgbd), "--out", str(tmp_path / "o"), *args])
    assert r.exit_code == code, r.output
    assert text in r.output
    assert "Traceback" not in r.output


def _tiny_capture(depth_value: float, n: int = 3) -> Capture:
    from woundview.types import CameraIntrinsics

    K = CameraIntrinsics(64, 48, 60.0, 60.0, 31.5, 23.5)
    rng = np.random.default_rng(0)
    frames = [
        RGBDFrame(
            rng.integers(0, 255, (48, 64, 3), dtype=np.uint8), np.full((48, 64), depth_value, np.float32), index=i
        )
        for i in range(n)
    ]
    return Capture(frames, K)


def test_too_few_frames_and_no_depth_are_clear_errors():
    with pytest.raises(InputError, match="the capture has 3 frame"):
        run_reconstruction(_tiny_capture(0.4), ReconstructConfig(keyframes=4))
    with pytest.raises(ReconstructionError, match="no valid depth in the wound region"):
        run_reconstruction(_tiny_capture(0.0), ReconstructConfig(keyframes=3))


def test_no_depth_in_the_wound_region(phantom_pis4_loaded):
    """Depth everywhere except on the wound: no surface is invented from the surroundings."""
    d = phantom_pis4_loaded
    cap = d["capture"]
    frames = []
    for f in cap.frames[:3]:
        depth = f.depth_m.copy()
        depth[d["masks"][f.index]] = 0.0
        frames.append(RGBDFrame(f.color, depth, index=f.index, name=f.name))
    holed = Capture(frames, cap.intrinsics)
    with pytest.raises(ReconstructionError, match="no valid depth in the wound region"):
        run_reconstruction(holed, ReconstructConfig(keyframes=3), masks={i: d["masks"][i] for i in range(3)})


def test_config_rejects_unknown_choices():
    with pytest.raises(InputError, match="registration 'icp'"):
        ReconstructConfig(registration="icp")
    with pytest.raises(InputError, match="mesher 'voxels'"):
        ReconstructConfig(mesher="voxels")
    with pytest.raises(InputError, match="keyframes"):
        ReconstructConfig(keyframes=0)


@pytest.fixture(scope="module")
def extreme_start():
    """pis4 on a 24-frame arc from one corner of the ±30° × ±30° range to the other (the sweep starts at an
    extreme, 70° from its end), with its ground truth."""
    from woundview.phantom.render import look_at
    from woundview.phantom.source import render_phantom

    poses = []
    for t in np.linspace(0.0, 1.0, 24):
        h, w = np.radians(-28 + 56 * t), np.radians(-20 + 40 * t + 8 * np.sin(np.pi * t))
        view = np.array([np.tan(h), np.tan(w), 1.0])
        poses.append(
            look_at(0.45 * view / np.linalg.norm(view), np.zeros(3), np.array([0.0, 1.0, 0.0]), 0.03 * np.sin(5 * t))
        )
    return render_phantom("pis4", poses=poses, seed=3)


def _worst_bed_displacement_mm(rec, gt):
    T_ref_world = invert_rigid(gt.T_world_camera[rec.reference_frame])
    bed = gt.wound_bed.transformed(T_ref_world, "ref").vertices_m
    worst = 0.0
    for k in rec.kept:
        D = k.T_reference_keyframe @ invert_rigid(T_ref_world @ gt.T_world_camera[k.index])
        worst = max(worst, float(np.linalg.norm(bed @ D[:3, :3].T + D[:3, 3] - bed, axis=1).max()))
    return 1000 * worst


def test_a_sweep_that_starts_at_an_extreme_is_registered_to_the_view_that_sees_the_wound_best(extreme_start):
    cap, gt = extreme_start.capture, extreme_start.gt
    rec = run_reconstruction(cap, ReconstructConfig(), masks=gt.masks)
    # keyframes 0, 8, 15, 23 at about -28°, -9°, +8°, +28°: the reference is one of the two near-frontal ones
    assert sorted(k.index for k in rec.keyframes) == [0, 8, 15, 23]
    assert rec.reference_frame in (8, 15)
    assert len(rec.kept) == 4, [k.reason for k in rec.keyframes]
    assert _worst_bed_displacement_mm(rec, gt) <= 0.3  # the target, max over the true bed
    pairs = rec.to_json()["registration_pairs"]
    assert len(pairs) == 6 and all(p["graph_error_m"] <= 0.0005 for p in pairs if p["accepted"])


def test_frame_ids_keep_the_first_as_the_reference_even_at_an_extreme(extreme_start):
    cap, gt = extreme_start.capture, extreme_start.gt
    rec = run_reconstruction(cap, ReconstructConfig(frame_ids=(0, 8, 15, 23)), masks=gt.masks)
    assert rec.reference_frame == 0 and rec.keyframes[0].index == 0
    assert len(rec.kept) >= 3, [k.reason for k in rec.keyframes]
    assert _worst_bed_displacement_mm(rec, gt) <= 0.3


def test_a_wound_outside_most_keyframes_is_rejected_not_measured_from_one(extreme_start):
    cap, gt = extreme_start.capture, extreme_start.gt
    masks = {i: (m if i == 8 else np.zeros_like(m)) for i, m in gt.masks.items()}
    with pytest.raises(ReconstructionError, match="the wound is in the masks of only 1 of the 4 registered"):
        run_reconstruction(cap, ReconstructConfig(frame_ids=(8, 0, 15, 23)), masks=masks)
