"""The synthetic phantom: ground truth against closed forms, masks against poses, the D435 noise model,
markers, determinism, the frame source and the ``phantom`` command."""

from __future__ import annotations

import json

import numpy as np
import pytest

from woundview.phantom import PRESETS, PhantomSource, read_ground_truth, render_phantom
from woundview.phantom.groundtruth import bed_mesh, phantom_measurements
from woundview.phantom.render import d435_intrinsics, depth_sigma_m, hand_held_arc
from woundview.types import invert_rigid


# ----------------------------------------------------------------------------------------------- ground truth
def test_flat_ellipse_area_is_pi_a_b_and_perimeter_ramanujan():
    m, beds, _ = phantom_measurements(PRESETS["flat"])
    a, b = (x * 1e3 for x in PRESETS["flat"].main_bed.semi_axes_m)
    area = np.pi * a * b
    # the bed mesh is inscribed in the ellipse: its area can only be smaller, by (2π/1440)²/6 ≈ 3e-6 relative
    assert area * (1 - 1e-5) <= m["area_mm2"] <= area
    h = ((a - b) / (a + b)) ** 2
    ramanujan = np.pi * (a + b) * (1 + 3 * h / (10 + np.sqrt(4 - 3 * h)))  # error ~1e-10 at this eccentricity
    assert abs(m["perimeter_mm"] - ramanujan) / ramanujan < 1e-6
    assert m["width_mm"] == pytest.approx(2 * a, abs=1e-6)  # a lies across (u), b head to toe (v)
    assert m["length_mm"] == pytest.approx(2 * b, abs=1e-6)
    assert m["box_length_mm"] == pytest.approx(2 * a, abs=1e-3)
    assert m["box_width_mm"] == pytest.approx(2 * b, abs=1e-3)
    assert m["box_depth_mm"] == pytest.approx(0.0, abs=1e-6)
    assert m["max_depth_mm"] == 0 and m["volume_mm3"] == 0 and m["mean_depth_mm"] == 0
    assert m["other_beds"]["count"] == 0


def test_bowl_depth_volume_area_against_closed_forms():
    from scipy.integrate import quad

    spec = PRESETS["bowl"]
    r, D = spec.main_bed.semi_axes_m[0] * 1e3, spec.main_bed.depth_m * 1e3
    m, _, _ = phantom_measurements(spec)
    k = D / r**2  # depth d(ρ) = D − kρ²: a paraboloid
    area = np.pi / (6 * k**2) * ((1 + 4 * k**2 * r**2) ** 1.5 - 1)
    assert m["area_mm2"] == pytest.approx(area, rel=2e-4)
    assert m["volume_mm3"] == pytest.approx(np.pi * r**2 * D / 2, rel=2e-4)
    assert m["max_depth_mm"] == pytest.approx(D, abs=1e-6)
    assert m["perimeter_mm"] == pytest.approx(2 * np.pi * r, rel=1e-6)
    # mean depth over the bed's surface area: ∫ d dA / ∫ dA with dA = √(1 + (2kρ)²) 2πρ dρ
    num = quad(lambda p: (D - k * p * p) * np.sqrt(1 + 4 * k * k * p * p) * 2 * np.pi * p, 0, r)[0]
    assert m["mean_depth_mm"] == pytest.approx(num / area, rel=5e-4)
    assert m["box_length_mm"] == pytest.approx(2 * r, abs=0.01)
    assert m["box_width_mm"] == pytest.approx(2 * r, abs=0.01)
    assert m["box_depth_mm"] == pytest.approx(D, abs=0.01)
    assert m["length_mm"] == pytest.approx(2 * r, abs=1e-6) and m["width_mm"] == pytest.approx(2 * r, abs=1e-6)


@pytest.mark.parametrize("preset", ["pis4", "heel"])
def test_volume_on_curved_skin_matches_closed_mesh_volume(preset):
    """The curvature-corrected integral against the divergence theorem on bed + intact-skin cap."""
    import trimesh

    spec = PRESETS[preset]
    m, _, _ = phantom_measurements(spec)
    verts, faces, uv = bed_mesh(spec.skin, spec.main_bed, n_phi=720, n_s=150)
    cap = spec.skin.point(uv[:, 0], uv[:, 1], 0.0)
    n = len(verts)
    closed = trimesh.Trimesh(
        np.concatenate([verts, cap]), np.concatenate([faces, faces[:, ::-1] + n]), process=True
    )  # process merges the shared outline vertices
    assert closed.is_watertight
    assert abs(closed.volume) * 1e9 == pytest.approx(m["volume_mm3"], rel=2e-3)
    # the bed lies below the intact skin everywhere, by at most max_depth
    depth = np.einsum("ij,ij->i", cap - verts, spec.skin.normal(uv[:, 0], uv[:, 1]))
    assert depth.min() > -1e-12 and depth.max() * 1e3 <= m["max_depth_mm"] + 1e-6


def test_presets_have_the_measurement_keys_and_sane_sizes():
    from woundview.types import MEASUREMENT_KEYS

    assert {"pis3", "pis4", "sd", "heel", "flat"} <= set(PRESETS)
    for name in ("pis3", "sd"):
        m, beds, _ = phantom_measurements(PRESETS[name])
        assert set(MEASUREMENT_KEYS) <= set(m)
        assert 10 < m["length_mm"] < 100 and 5 < m["width_mm"] < 100
    assert phantom_measurements(PRESETS["pis3"])[0]["other_beds"]["count"] == 1
    sd = phantom_measurements(PRESETS["sd"])[0]
    assert sd["length_mm"] > 3 * sd["width_mm"] and 10 < sd["max_depth_mm"] < 20


# ------------------------------------------------------------------------------------------------ camera path
def test_arc_steps_distances_and_head_up():
    poses = hand_held_arc(40, seed=0)
    views = np.array([T[:3, 3] - 0 for T in poses])
    dirs = views / np.linalg.norm(views, axis=1, keepdims=True)
    steps = np.degrees(np.arccos(np.clip(np.sum(dirs[1:] * dirs[:-1], axis=1), -1, 1)))
    assert steps.min() >= 3.0 and steps.max() <= 9.0
    dist = np.linalg.norm(views, axis=1)
    assert dist.min() >= 0.40 and dist.max() <= 0.50
    tilt_x = np.degrees(np.arctan2(dirs[:, 0], dirs[:, 2]))
    tilt_y = np.degrees(np.arctan2(dirs[:, 1], dirs[:, 2]))
    assert np.abs(tilt_x).max() <= 30.5 and np.abs(tilt_y).max() <= 30.5
    assert np.abs(tilt_x).max() > 25 and np.abs(tilt_y).max() > 25  # the arc really covers ±30°
    for T in poses:
        up_image = -T[:3, 1]  # OpenCV: +Y is image-down
        assert np.degrees(np.arccos(up_image @ [0, 1, 0] / np.linalg.norm(up_image))) < 45
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    fine = hand_held_arc(300, seed=0)
    d = np.array([T[:3, 3] for T in fine])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.clip(np.sum(d[1:] * d[:-1], axis=1), -1, 1))).max() < 2.0


# ------------------------------------------------------------------------------------- rendered captures
def _project(T_world_camera, K, points_world):
    T = invert_rigid(T_world_camera)
    pc = points_world @ T[:3, :3].T + T[:3, 3]
    uv = K.project(pc)
    return np.round(uv).astype(int), pc[:, 2]


def test_gt_masks_agree_with_poses(phantom_pis4):
    from woundview.sources import read_capture

    gt = read_ground_truth(phantom_pis4)
    cap = read_capture(phantom_pis4)
    K = cap.intrinsics
    assert len(gt.masks) == len(cap) == len(gt.T_world_camera) == 40
    assert not cap.masks  # the ground truth never goes into OUT/masks
    spec = gt.spec
    bed = spec.main_bed
    rng = np.random.default_rng(1)
    phi = rng.uniform(0, 2 * np.pi, 3000)
    inner_uv = bed.polar_uv(rng.uniform(0, 0.9, 3000), phi)
    inner = spec.skin.point(*inner_uv, -bed.depth(*inner_uv))
    outer_uv = bed.polar_uv(rng.uniform(1.15, 1.6, 3000), phi)
    outer = spec.skin.point(*outer_uv, 0.0)
    for i in range(0, 40, 3):
        T = gt.T_world_camera[i]
        m = gt.masks[i]
        (px, z) = _project(T, K, inner)
        ok = (px[:, 0] >= 0) & (px[:, 0] < K.width) & (px[:, 1] >= 0) & (px[:, 1] < K.height)
        assert ok.mean() > 0.99
        assert m[px[ok, 1], px[ok, 0]].mean() > 0.99, f"frame {i}"
        (po, zo) = _project(T, K, outer)
        d = cap.frames[i].depth_m[po[:, 1], po[:, 0]]
        visible = (d > 0) & (np.abs(d - zo) < 0.004)  # a point of skin seen by this pixel (not hidden by a fold)
        assert visible.mean() > 0.8
        assert not m[po[visible, 1], po[visible, 0]].any(), f"frame {i}"


def test_depth_noise_statistics(phantom_factory):
    """On the flat skin: σ at 43–47 cm ≈ 0.85 mm (+ 1 mm quantisation), half correlated, ~1 % dropouts."""
    from woundview.sources import read_capture

    path = phantom_factory("flat", frames=6, markers=False)
    cap = read_capture(path)
    gt = read_ground_truth(path)
    K = cap.intrinsics
    bed = gt.spec.main_bed
    res, lag1, drops, n_all = [], [], 0, 0
    uu, vv = np.meshgrid(np.arange(K.width), np.arange(K.height))
    rays_c = np.stack([(uu - K.cx) / K.fx, (vv - K.cy) / K.fy, np.ones_like(uu, float)], -1)
    for f, T in zip(cap.frames, gt.T_world_camera):
        d_w = rays_c @ T[:3, :3].T  # ray directions in the world for camera z = 1
        z_true = -T[2, 3] / d_w[..., 2]  # the skin plane z = 0
        xw = T[0, 3] + z_true * d_w[..., 0]
        yw = T[1, 3] + z_true * d_w[..., 1]
        sel = (z_true > 0.43) & (z_true < 0.47) & (np.abs(xw) < 0.12) & (np.abs(yw) < 0.12)
        sel &= bed.radius_s(xw, yw) > 1.3  # intact skin only
        n_all += sel.sum()
        drops += (sel & (f.depth_m == 0)).sum()
        good = sel & (f.depth_m > 0)
        r = np.where(good, f.depth_m - z_true, np.nan)
        res.append(r[good])
        pair = good[:, 1:] & good[:, :-1]
        lag1.append(np.stack([r[:, 1:][pair], r[:, :-1][pair]]))
        units = f.depth_m[f.depth_m > 0].astype(np.float64) * 1000
        assert np.abs(units - np.round(units)).max() < 1e-3  # 1 mm depth units
    res = np.concatenate(res)
    assert len(res) > 50_000
    sigma = depth_sigma_m(0.45)
    assert sigma * 1e3 == pytest.approx(0.846, abs=0.002)
    expected = np.sqrt(sigma**2 + 1e-6 / 12)  # plus the quantisation's variance
    assert abs(res.mean()) < 0.1e-3
    assert 0.9 * expected < res.std() < 1.1 * expected  # 0.80–0.98 mm
    a, b = np.concatenate(lag1, axis=1)
    corr = np.corrcoef(a, b)[0, 1]
    assert 0.3 < corr < 0.6  # half the variance correlated over ~1.5 px, half white
    assert 0.006 < drops / n_all < 0.02


def _detect(color):
    import cv2

    # 13 mm at 45 cm is ~20 px, ~3 px a cell: sampling the cells at 8 px (default 4) decodes 85 % of these frames
    # where the defaults decode about 60 %
    params = cv2.aruco.DetectorParameters()
    params.perspectiveRemovePixelPerCell = 8
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), params)
    corners, ids, _ = det.detectMarkers(cv2.cvtColor(color, cv2.COLOR_RGB2GRAY))
    return corners, set() if ids is None else set(int(i) for i in ids.ravel())


def test_markers_detected_when_on_and_sized_13mm(phantom_pis4):
    from woundview.sources import read_capture

    cap = read_capture(phantom_pis4)
    both = 0
    for f in cap.frames:
        corners, ids = _detect(f.color)
        assert ids <= {0, 1}
        both += ids == {0, 1}
    assert both >= 0.75 * len(cap)
    # the marker's side in 3D, lifted from frame 0's depth (a flat-ish patch at 45 cm): 13 mm within 5 %
    corners, _ = _detect(cap.frames[0].color)
    f = cap.frames[0]
    for c in corners:
        c = c.reshape(4, 2)
        z = np.median(
            f.depth_m[
                int(c[:, 1].mean()) - 3 : int(c[:, 1].mean()) + 4, int(c[:, 0].mean()) - 3 : int(c[:, 0].mean()) + 4
            ]
        )
        p = cap.intrinsics.backproject(c[:, 0], c[:, 1], np.full(4, z))
        side = np.linalg.norm(p - np.roll(p, 1, axis=0), axis=1).mean()
        assert side == pytest.approx(0.013, rel=0.05)


def test_no_markers_when_off(phantom_factory):
    from woundview.sources import read_capture

    cap = read_capture(phantom_factory("pis4", frames=6, markers=False))
    assert all(not _detect(f.color)[1] for f in cap.frames)


def test_determinism_with_a_seed():
    a = render_phantom("heel", frames=2, seed=3, width=320, height=240)
    b = render_phantom("heel", frames=2, seed=3, width=320, height=240)
    c = render_phantom("heel", frames=2, seed=4, width=320, height=240)
    for fa, fb, fc in zip(a.capture.frames, b.capture.frames, c.capture.frames):
        assert np.array_equal(fa.color, fb.color) and np.array_equal(fa.depth_m, fb.depth_m)
        assert not np.array_equal(fa.depth_m, fc.depth_m)
    assert all(np.array_equal(a.gt.masks[i], b.gt.masks[i]) for i in a.gt.masks)
    assert a.capture.intrinsics == d435_intrinsics(320, 240)
    assert a.capture.source_kind == "phantom" and not a.capture.masks and a.capture.depth_scale == 1000
    assert a.gt.measurements["area_mm2"] == c.gt.measurements["area_mm2"]  # the shape belongs to the preset


def test_source_matches_render_and_loops():
    ref = render_phantom("flat", frames=3, seed=2, width=160, height=120)
    src = PhantomSource("flat", frames=3, seed=2, width=160, height=120)
    frames = list(src)
    assert [f.index for f in frames] == [0, 1, 2]
    for f, g in zip(frames, ref.capture.frames):
        assert np.array_equal(f.color, g.color) and np.array_equal(f.depth_m, g.depth_m)
    assert all(np.array_equal(src.gt.masks[i], ref.gt.masks[i]) for i in range(3))
    assert src.read_capture(max_frames=2).source_kind == "phantom"
    looping = PhantomSource("flat", frames=3, seed=2, width=160, height=120, loop=True)
    it = iter(looping)
    got = [next(it) for _ in range(7)]
    assert [f.index for f in got] == list(range(7))
    assert np.array_equal(got[4].depth_m, frames[1].depth_m)
    looping.close()


def test_bad_options_raise_input_errors():
    from woundview.errors import InputError

    with pytest.raises(InputError, match="preset"):
        render_phantom("nope", frames=1)
    with pytest.raises(InputError, match="skin"):
        render_phantom("flat", frames=1, skin="green")
    with pytest.raises(InputError, match="frames"):
        render_phantom("flat", frames=0)


# ----------------------------------------------------------------------------------------------------- CLI
def test_cli_writes_the_layout_and_info_reads_it(tmp_path):
    from click.testing import CliRunner

    from woundview.cli import main

    out = tmp_path / "demo"
    r = CliRunner().invoke(
        main, ["phantom", str(out), "--wound", "pis3", "--frames", "3", "--skin", "dark", "--seed", "5"]
    )
    assert r.exit_code == 0, r.output
    assert "area:" in r.output
    names = sorted(p.stem for p in (out / "color").glob("*.png"))
    assert names == ["000000", "000001", "000002"] and len(list((out / "depth").glob("*.png"))) == 3
    assert sorted(p.stem for p in (out / "gt" / "masks").glob("*.png")) == names
    assert not (out / "masks").exists()
    lines = (out / "gt" / "poses.txt").read_text().split("\n")
    assert len([ln for ln in lines if ln]) == 3 and all(len(ln.split()) == 16 for ln in lines if ln)
    m = json.loads((out / "gt" / "measurements.json").read_text())
    assert m["schema"] == "woundview/measurements/1" and m["reference_frame"] == 0
    assert m["other_beds"]["count"] == 1 and len(m["head_direction"]) == 3
    gt = read_ground_truth(out)
    assert gt.wound_bed.n_faces > 10_000 and gt.surface.n_faces > gt.wound_bed.n_faces
    # image-up is the head: the head direction in the reference camera points up the image (−Y)
    assert m["head_direction"][1] < -0.9

    r = CliRunner().invoke(main, ["info", str(out), "--json"])
    assert r.exit_code == 0, r.output
    info = json.loads(r.output)
    assert info["frames"] == 3 and info["resolution"] == [640, 480] and info["masks"] == 0
    assert info["valid_depth_fraction"]["mean"] > 0.9 and 0.3 < info["depth_range_m"][0] < 0.5
    assert info["device"]["preset"] == "pis3" and info["device"]["skin_tone"] == "dark"

    # a previous phantom output is replaced; any other non-empty folder is refused
    r = CliRunner().invoke(main, ["phantom", str(out), "--wound", "flat", "--frames", "2"])
    assert r.exit_code == 0, r.output
    assert len(list((out / "color").glob("*.png"))) == 2
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    r = CliRunner().invoke(main, ["phantom", str(other), "--frames", "2"])
    assert r.exit_code == 1 and "not empty" in r.output and (other / "notes.txt").exists()
    r = CliRunner().invoke(main, ["phantom", str(tmp_path / "x"), "--wound", "nope"])
    assert r.exit_code == 2


def test_db3_format_plays_back_to_the_same_frames(tmp_path):
    rs = pytest.importorskip("woundview.sources.realsense")
    if not hasattr(rs, "write_recording"):
        pytest.skip("the RealSense recorder is not there yet")
    from woundview.phantom import write_phantom
    from woundview.sources import read_capture

    folder = write_phantom(tmp_path / "f", preset="flat", frames=3, seed=1)
    db3 = write_phantom(tmp_path / "r", preset="flat", frames=3, seed=1, format="db3")
    assert db3.name == "capture.db3" and (tmp_path / "r" / "gt" / "measurements.json").is_file()
    a, b = read_capture(folder), read_capture(db3, filters=False)
    assert len(a) == len(b) == 3
    for fa, fb in zip(a.frames, b.frames):
        assert np.array_equal(fa.color, fb.color)
        assert np.abs(fa.depth_m - fb.depth_m).max() <= 0.001 + 1e-6
