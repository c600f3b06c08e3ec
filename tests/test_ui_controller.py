"""The app's controller and its pure helpers, without a browser or a viser server."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from _ui_standins import (
    DISK_R_M,
    PLANE_Z_M,
    K,
    disk_mask,
    plane_mesh,
    standin_load,
    standin_measure,
    standin_remeasure,
    standin_view,
    synthetic_frame,
)

from woundview.errors import InputError
from woundview.sources.folder import FolderSource, write_capture_folder
from woundview.types import Capture, Measurements, Quality, RGBDFrame
from woundview.ui.controller import AppController, CaptureConfig, quantize_like_folder
from woundview.ui.edits import edit_mask, pixel_from_ray_on_plane, project_to_keyframes, ray_mesh_hit
from woundview.ui.live import HintLimits, capture_hints, decimate_cloud

PX_AREA_MM2 = (PLANE_Z_M / K.fx) * (PLANE_Z_M / K.fy) * 1e6


def make_controller(tmp_path, *, replay=True, frames=12, measure=standin_measure) -> AppController:
    return AppController(
        measure=measure,
        view=standin_view,
        remeasure=standin_remeasure,
        load=standin_load,
        segment=lambda rgb: (rgb[..., 0] > 150) & (rgb[..., 1] < 90),
        data_dir=tmp_path,
        intrinsics=K,
        replay=replay,
        capture=CaptureConfig(max_frames=frames),
        background=lambda fn: fn(),
    )


def sweep(c: AppController, indices) -> None:
    for i in indices:
        c.on_frame(synthetic_frame(i))


def captured(tmp_path) -> AppController:
    c = make_controller(tmp_path)
    assert c.start_capture("tablet").ok
    sweep(c, [7, 8, 9, 10, 11] + list(range(12)) + [0])
    assert c.stage == "result", c.message
    return c


# -- capture ------------------------------------------------------------------------------------------
def test_replay_capture_starts_at_the_sweep_start_and_ends_by_itself(tmp_path):
    c = make_controller(tmp_path)
    sweep(c, [3, 4])
    assert c.stage == "live" and c.cloud is not None
    assert c.start_capture("tablet").ok
    sweep(c, [5, 6, 7, 8, 9, 10, 11])
    assert c.stage == "waiting" and not c.frames  # not mid-sweep
    sweep(c, range(12))
    assert c.stage == "result"
    assert [f.index for f in c.capture.frames] == list(range(12))
    v = c.result
    assert v.number == 1 and v.label == "automatic"
    # the stand-in measures the disk's pixels: analytic area of the rasterised disk
    assert v.view.measurements.area_mm2 == pytest.approx(disk_mask().sum() * PX_AREA_MM2)
    assert abs(v.view.measurements.area_mm2 - np.pi * (DISK_R_M * 1e3) ** 2) < 0.05 * np.pi * 400


def test_live_capture_ends_by_a_second_press(tmp_path):
    c = make_controller(tmp_path, replay=False, frames=100)
    assert c.start_capture().ok
    assert c.stage == "capturing"
    sweep(c, range(5))
    assert c.progress[1] == pytest.approx(0.05)
    assert c.finish_sweep().ok
    assert c.stage == "result" and len(c.capture.frames) == 5


def test_one_capture_at_a_time_across_clients(tmp_path):
    gate = threading.Event()
    c = make_controller(tmp_path, replay=False)
    replies = []

    def press(i):
        gate.wait()
        replies.append(c.start_capture(f"client {i}"))

    threads = [threading.Thread(target=press, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    gate.set()
    for t in threads:
        t.join()
    assert sum(r.ok for r in replies) == 1
    refused = [r for r in replies if not r.ok]
    assert all("One capture at a time" in r.message for r in refused)


def test_capture_refused_politely_while_processing(tmp_path):
    release = threading.Event()
    seen = []

    def slow_measure(capture, **kw):
        seen.append(c.start_capture("second tablet"))
        return standin_measure(capture, **kw)

    c = make_controller(tmp_path, replay=False, measure=slow_measure)
    c.start_capture("first tablet")
    sweep(c, range(3))
    c.finish_sweep()
    release.set()
    assert not seen[0].ok and "being processed" in seen[0].message and "first tablet" in seen[0].message


def test_too_short_sweep_and_camera_loss_are_not_measured(tmp_path):
    c = make_controller(tmp_path, replay=False)
    c.start_capture()
    sweep(c, [0])
    assert not c.finish_sweep().ok and c.stage == "failed" and not c.versions
    c.start_capture()
    sweep(c, range(4))
    c.source_failed("USB link lost")
    assert c.stage == "failed" and not c.versions and "USB" in c.message
    assert not c.finish_sweep().ok


def test_quantised_frames_equal_a_saved_and_reread_capture(tmp_path):
    """What the app measures is exactly what `woundview measure` reads from the saved capture folder."""
    rng = np.random.default_rng(1)
    frames = []
    for i in range(3):
        f = synthetic_frame(i)
        depth = (0.25 + 0.2 * rng.random(f.depth_m.shape)).astype(np.float32)
        depth[rng.random(depth.shape) < 0.1] = 0
        frames.append(quantize_like_folder(RGBDFrame(f.color, depth, index=40 + i), i, 1000.0))
    cap = Capture(frames, K, depth_scale=1000.0)
    write_capture_folder(cap, tmp_path / "cap", masks=False)
    back = FolderSource(tmp_path / "cap").read_capture()
    assert back.intrinsics == K
    for a, b in zip(frames, back.frames):
        assert (a.index, a.name, a.timestamp_s) == (b.index, b.name, b.timestamp_s)
        np.testing.assert_array_equal(a.color, b.color)
        np.testing.assert_array_equal(a.depth_m, b.depth_m)
        assert a.depth_m.dtype == b.depth_m.dtype == np.float32


# -- corrections --------------------------------------------------------------------------------------
def test_tap_on_image_removes_a_region_as_a_new_version(tmp_path):
    c = captured(tmp_path)
    before = c.result.view.measurements.area_mm2
    kf = c.result.view.keyframes[0]
    u, v = int(K.cx), int(K.cy)
    assert kf.mask[v, u]
    r = c.correct_at_pixel(0, u, v, "remove", confirm=True)
    assert r.ok, r.message
    assert [x.number for x in c.versions] == [1, 2]
    after = c.result.view.measurements.area_mm2
    n = len(c.result.view.keyframes)
    assert after == pytest.approx(before * (n - 1) / n)  # one of n keyframes lost its whole disk
    assert c.versions[0].view.measurements.area_mm2 == before  # the automatic version is kept
    assert c.versions[0].view.keyframes[0].mask[v, u]
    assert not c.correct_at_pixel(0, 2, 2, "remove").ok  # nothing there
    assert len(c.versions) == 2


def _pixel_grid():
    v, u = np.mgrid[0 : K.height, 0 : K.width]
    return u, v


def notched_controller(tmp_path, **kw) -> AppController:
    """The stand-in whose automatic masks miss the disk's right edge (columns from cx + 4 on): a missed patch of
    wound bed beside the outline."""
    u, _ = _pixel_grid()

    def notched_measure(capture, *, masks=None, progress=None):
        r = standin_measure(capture, progress=progress)
        return standin_remeasure(r, masks={i: m & (u < K.cx + 4) for i, m in r.masks.items()})

    c = AppController(
        measure=notched_measure,
        view=standin_view,
        remeasure=standin_remeasure,
        load=standin_load,
        data_dir=tmp_path,
        intrinsics=K,
        replay=True,
        capture=CaptureConfig(max_frames=12),
        background=lambda fn: fn(),
        **kw,
    )
    assert c.start_capture("tablet").ok
    sweep(c, list(range(12)) + [0])
    assert c.stage == "result", c.message
    return c


def test_a_tap_on_skin_beside_the_outline_adds_nothing(tmp_path):
    """The issue's tap: "Add region" just outside the outline, on skin — it used to add skin (+44 %)."""
    c = captured(tmp_path)
    before = c.result.view.measurements.area_mm2
    hit = ray_mesh_hit(c.result.view.mesh, np.zeros(3), np.array([DISK_R_M + 0.002, 0.0, PLANE_Z_M]))
    r = c.correct_at_point(hit, "add")
    assert not r.ok and "skin" in r.message
    assert len(c.versions) == 1 and c.pending is None and c.result.view.measurements.area_mm2 == before
    u, v = int(K.cx + 13), int(K.cy)  # 3 px outside the disk's 10 px radius
    assert not c.result.view.keyframes[0].mask[v, u]
    assert not c.correct_at_pixel(0, u, v, "add").ok and len(c.versions) == 1


def test_an_added_region_is_previewed_and_stops_at_the_wounds_colour_edge(tmp_path):
    c = notched_controller(tmp_path)
    disk = disk_mask()
    kf = c.result.view.keyframes[0]
    missed = disk & ~kf.mask
    assert missed.sum() > 50
    r = c.preview_at_pixel(0, int(K.cx + 7), int(K.cy), "add")
    assert r.ok and r.message.startswith("Preview") and "Apply" in r.message, r.message
    assert len(c.versions) == 1 and c.pending is not None  # not a version yet
    np.testing.assert_array_equal(c.pending.regions[kf.index], missed)  # exactly the missed wound, no skin
    assert c.pending.needs_confirmation is False  # +10 %: one of three keyframes gains 30 %
    assert c.apply_correction().ok and [v.number for v in c.versions] == [1, 2] and c.pending is None
    np.testing.assert_array_equal(c.result.view.keyframes[0].mask, disk)
    assert c.result.view.keyframes[1].mask.sum() == c.versions[0].view.keyframes[1].mask.sum()  # one image tapped
    # Discard leaves nothing behind
    assert c.preview_at_pixel(1, int(K.cx + 7), int(K.cy), "add").ok
    assert c.discard_correction().ok and c.pending is None and len(c.versions) == 2


def test_remove_takes_the_grown_region_not_the_whole_piece(tmp_path):
    """A skin patch wrongly joined to the outline: Remove on it takes the patch away and leaves the wound."""
    c = captured(tmp_path)
    u, v = _pixel_grid()
    patch = (u >= K.cx + 8) & (u < K.cx + 20) & (np.abs(v - K.cy) < 4) & ~disk_mask()
    kf = c.result.view.keyframes[0]
    c.versions[0].view.keyframes[0].mask = kf.mask | patch  # one piece: the disk with skin attached
    c.versions[0].result.masks[kf.index] = kf.mask.copy()
    r = c.preview_at_pixel(0, int(K.cx + 16), int(K.cy), "remove")
    assert r.ok, r.message
    np.testing.assert_array_equal(c.pending.regions[kf.index], patch)
    assert c.apply_correction(confirm=True).ok
    np.testing.assert_array_equal(c.result.view.keyframes[0].mask, disk_mask())


def test_a_grown_region_stops_at_a_depth_step():
    from woundview.ui.edits import grow_region

    u, v = _pixel_grid()
    f = synthetic_frame(0)
    disk = disk_mask()
    depth = f.depth_m.copy()
    depth[u >= K.cx + 3] += 0.01  # the disk's right part lies 1 cm deeper: a wall between
    e = grow_region(disk & (u < K.cx - 3), f.color, int(K.cx), int(K.cy), "add", depth_m=depth)
    assert e.changed and not (e.region & (u >= K.cx + 2)).any()  # the step's pixels and beyond stay out
    assert (e.region == (disk & (u >= K.cx - 3) & (u < K.cx + 2))).all()
    e2 = grow_region(disk & (u < K.cx - 3), f.color, int(K.cx), int(K.cy), "add")  # no depth: the whole rest
    np.testing.assert_array_equal(e2.region, disk & (u >= K.cx - 3))


def test_a_large_change_asks_for_confirmation_and_undo_takes_it_back(tmp_path):
    c = captured(tmp_path)
    before = c.result.view.measurements.area_mm2
    assert c.preview_at_pixel(0, int(K.cx), int(K.cy), "remove").ok  # one of three keyframes loses its wound
    assert c.pending.needs_confirmation and c.pending.area_change == pytest.approx(-1 / 3)
    r = c.apply_correction()
    assert not r.ok and "more than 25 %" in r.message and len(c.versions) == 1
    assert c.apply_correction().ok and len(c.versions) == 2  # the second Apply confirms
    assert c.result.view.measurements.area_mm2 == pytest.approx(before * 2 / 3)
    r = c.undo_correction()
    assert r.ok and len(c.versions) == 1 and c.result.number == 1, r.message
    assert c.result.view.measurements.area_mm2 == before
    assert not c.undo_correction().ok  # nothing left to undo
    # a preview is undone by discarding it
    assert c.preview_at_pixel(0, int(K.cx), int(K.cy), "remove").ok and c.undo_correction().ok
    assert c.pending is None and len(c.versions) == 1


def test_corrections_need_a_signed_in_operator(tmp_path):
    from woundview.records import Actor

    c = notched_controller(tmp_path, records=object())  # a records store: who corrects must be known
    u, v = int(K.cx + 7), int(K.cy)
    r = c.correct_at_pixel(0, u, v, "add")
    assert not r.ok and "Sign in" in r.message and c.pending is None
    assert not c.correct_at_pixel(0, u, v, "add", Actor("v1", "viewer", "t")).ok  # a viewer only looks
    assert not c.choose_bed(1).ok and not c.turn_head(1.0).ok and not c.undo_correction().ok
    nurse = Actor("nurse1", "operator", "10.0.0.5")
    assert c.correct_at_pixel(0, u, v, "add", nurse).ok and len(c.versions) == 2
    assert "outline edited by nurse1" in c.result.view.measurements.quality.reasons


def test_an_edit_never_upgrades_the_verdict_by_itself(tmp_path):
    """The automatic outline is low confidence (the model is unsure of its edge); a correction re-measured as
    ok stays low confidence, with the reason, and says it was edited and by whom."""
    from woundview.records import Actor
    from woundview.ui.edits import edited_verdict

    band = "the segmentation model is unsure of the wound's edge"
    u, _ = _pixel_grid()

    def unsure_measure(capture, *, masks=None, progress=None):
        r = standin_remeasure(standin_measure(capture), masks=None)
        r.masks = {i: m & (u < K.cx + 4) for i, m in r.masks.items()}
        r = standin_remeasure(r)
        r.measurements.quality.downgrade("low_confidence", band, keys=("area_mm2", "perimeter_mm"))
        return r

    c = AppController(
        measure=unsure_measure,
        view=standin_view,
        remeasure=standin_remeasure,
        load=standin_load,
        data_dir=tmp_path,
        intrinsics=K,
        replay=True,
        capture=CaptureConfig(max_frames=12),
        background=lambda fn: fn(),
        records=object(),
    )
    c.start_capture("t")
    sweep(c, list(range(12)) + [0])
    assert c.result.view.measurements.quality.status == "low_confidence"
    assert c.correct_at_pixel(0, int(K.cx + 7), int(K.cy), "add", Actor("nurse1", "operator", "t")).ok
    q = c.result.view.measurements.quality
    assert q.status == "low_confidence" and q.status_of("area_mm2") == "low_confidence"
    assert band in q.reasons_of("area_mm2") and "outline edited by nurse1" in q.reasons_of("area_mm2")
    assert q.status_of("max_depth_mm") == "ok" and q.status_of("length_mm") == "ok"  # nothing made worse either
    # the rule itself, on Quality objects: worse stays worse, better does not become better
    from woundview.types import Quality

    parent, new = Quality(), Quality()
    parent.downgrade("low_confidence", "keyframe(s) dropped by registration")
    edited_verdict(new, parent, "nurse2")
    assert all(new.status_of(k) == "low_confidence" for k in new.by_measure)
    worse = Quality()
    worse.downgrade("rejected", "no wound in any mask")
    edited_verdict(worse, Quality(), "nurse2")
    assert worse.status == "rejected"


def test_the_edge_band_is_evaluated_again_on_the_edited_edge():
    """The model's own probabilities judge the edited edge: an edge moved into pixels the model was unsure of
    reads low confidence though the automatic edge read ok."""
    from woundview.types import Quality
    from woundview.ui.edits import rescore_edge_band

    u, v = _pixel_grid()
    disk = disk_mask()
    prob = np.where(disk, 0.95, 0.02).astype(np.float32)
    unsure = (u >= K.cx + 10) & (u < K.cx + 22) & (np.abs(v - K.cy) < 8)
    prob[unsure & ~disk] = 0.5
    q0 = Quality()
    conf0 = rescore_edge_band(q0, {}, {0: disk & ~unsure}, {0: prob}, limit=0.05)
    # the unsure patch lies next to the automatic edge too: that edge's band counts it
    assert conf0[0]["edge_band"] > 0.05 and q0.status == "low_confidence"
    sharp = np.where(disk, 0.95, 0.02).astype(np.float32)
    q1 = Quality()
    rescore_edge_band(q1, {}, {0: disk}, {0: sharp}, limit=0.05)
    assert q1.status == "ok"
    q2 = Quality()
    conf2 = rescore_edge_band(q2, {}, {0: disk | (unsure & (u < K.cx + 14))}, {0: prob}, limit=0.05)
    assert conf2[0]["edge_band"] > 0.05 and q2.status_of("area_mm2") == "low_confidence"
    assert q2.status_of("max_depth_mm") == "ok"  # the edge rule leaves the deepest point alone


def test_bed_and_head_direction_make_versions(tmp_path):
    c = captured(tmp_path)
    assert c.choose_bed(1).ok and c.result.view.bed == 1 and c.result.label == "bed 2"
    assert not c.choose_bed(1).ok and not c.choose_bed(5).ok
    assert c.turn_head(np.pi / 2).ok and c.result.view.head_angle_rad == pytest.approx(np.pi / 2)
    assert not c.turn_head(np.pi / 2 + 2 * np.pi).ok  # same direction
    assert [v.number for v in c.versions] == [1, 2, 3]
    assert c.select_version(1).ok and c.result.label == "automatic"


# -- sessions -----------------------------------------------------------------------------------------
def test_save_and_reopen_a_session(tmp_path):
    c = captured(tmp_path)
    assert c.correct_at_pixel(0, int(K.cx), int(K.cy), "remove", confirm=True).ok
    for bad in ("", "../etc", "a b", "x" * 65):
        assert not c.save(bad, "w1").ok
    r = c.save("P-001", "left-heel")
    assert r.ok, r.message
    d = c.saved_dir
    assert d.parent == tmp_path / "sessions" / "P-001" / "left-heel"
    assert (d / "v1" / "measurements.json").is_file() and (d / "v2" / "measurements.json").is_file()
    assert (d / "capture" / "camera_intrinsic.json").is_file()
    assert not list(d.parent.glob("*.tmp"))
    rows = c.saved_sessions()
    assert rows[0]["patient_id"] == "P-001" and [v["label"] for v in rows[0]["versions"]][0] == "automatic"
    areas = [v.view.measurements.area_mm2 for v in c.versions]
    c2 = make_controller(tmp_path)
    assert c2.reopen_saved(rows[0]["path"]).ok
    assert [v.view.measurements.area_mm2 for v in c2.versions] == pytest.approx(areas)
    assert c2.result.number == 2 and c2.session_ids == ("P-001", "left-heel")


def test_nothing_to_save_before_a_result(tmp_path):
    c = make_controller(tmp_path)
    assert not c.save("P1", "W1").ok


# -- live helpers -------------------------------------------------------------------------------------
def test_decimated_cloud_respects_the_budget_and_backprojects_pixel_centres():
    f = synthetic_frame(0)
    depth = f.depth_m.copy()
    depth[:10] = 0
    pts, cols = decimate_cloud(depth, f.color, K, 500)
    assert 0 < len(pts) <= 500 and pts.dtype == np.float32 and cols.dtype == np.uint8
    np.testing.assert_allclose(pts[:, 2], PLANE_Z_M, atol=1e-6)
    # oracle: every point is the back-projection of a pixel centre with valid depth
    u = np.round(pts[:, 0] / PLANE_Z_M * K.fx + K.cx)
    v = np.round(pts[:, 1] / PLANE_Z_M * K.fy + K.cy)
    np.testing.assert_allclose(pts[:, 0], (u - K.cx) / K.fx * PLANE_Z_M, atol=1e-6)
    assert np.all(depth[v.astype(int), u.astype(int)] > 0)
    assert len(decimate_cloud(np.zeros_like(depth), f.color, K, 500)[0]) == 0
    with pytest.raises(InputError):
        decimate_cloud(depth, f.color, K, 0)


def test_capture_hints():
    f = synthetic_frame(0)
    mask = disk_mask()
    # the stand-in plane lies nearer than the protocol's 40–50 cm (its small frames): limits around it
    lim = HintLimits(near_m=PLANE_Z_M - 0.05, far_m=PLANE_Z_M + 0.05)
    h = capture_hints(f.depth_m, f.color, mask, lim)
    assert h.all_ok and h.distance_m == pytest.approx(PLANE_Z_M)
    near = capture_hints(f.depth_m * 0.5, f.color, mask, lim)
    assert not near.items[0].ok and "move back" in near.items[0].text
    import cv2

    blurred = cv2.GaussianBlur(f.color, (0, 0), 6)
    assert not [i for i in capture_hints(f.depth_m, blurred, mask).items if i.key == "blur"][0].ok
    holes = f.depth_m.copy()
    holes[::2] = 0
    assert not [i for i in capture_hints(holes, f.color, mask).items if i.key == "depth"][0].ok
    edge = np.zeros_like(mask)
    edge[:, :30] = True
    wound = [i for i in capture_hints(f.depth_m, f.color, edge).items if i.key == "wound"][0]
    assert not wound.ok and "edge" in wound.text
    none = [i for i in capture_hints(f.depth_m, f.color, None).items if i.key == "wound"][0]
    assert not none.ok
    assert HintLimits().near_m < HintLimits().far_m


# -- edits --------------------------------------------------------------------------------------------
def test_edit_mask_remove_and_add():
    rgb = np.full((60, 80, 3), 200, np.uint8)
    rgb[20:40, 50:70] = (90, 20, 20)  # a missed patch of wound colour
    mask = np.zeros((60, 80), bool)
    mask[5:15, 5:15] = True
    mask[40:50, 5:15] = True
    removed = edit_mask(mask, rgb, 8, 8, "remove")
    assert not removed[5:15, 5:15].any() and removed[40:50, 5:15].all()
    np.testing.assert_array_equal(edit_mask(mask, rgb, 30, 30, "remove"), mask)
    added = edit_mask(mask, rgb, 60, 30, "add", radius_px=30)
    assert added[20:40, 50:70].all() and added.sum() == mask.sum() + 400  # grows to the colour edge only
    small = edit_mask(mask, rgb, 60, 30, "add", radius_px=5)
    assert (small & ~mask).sum() <= np.pi * 36 and small[30, 60]
    with pytest.raises(InputError):
        edit_mask(mask, rgb, 100, 3, "add")
    with pytest.raises(InputError):
        edit_mask(mask, rgb, 3, 3, "paint")


def test_projection_into_keyframes_and_image_taps():
    T_shift = np.eye(4)
    T_shift[0, 3] = 0.5  # this keyframe sits 0.5 m to the right: the point falls outside its image
    p = np.array([0.01, -0.005, PLANE_Z_M])
    hits = project_to_keyframes(p, [np.eye(4), T_shift], K, [None, None])
    assert [h.keyframe for h in hits] == [0]
    u, v = K.project(p[None])[0]
    assert (hits[0].u, hits[0].v) == (round(u), round(v))
    occluder = np.full((K.height, K.width), 0.1, np.float32)
    assert project_to_keyframes(p, [np.eye(4)], K, [occluder]) == []  # hidden behind a nearer surface
    assert pixel_from_ray_on_plane(np.zeros(3), p, 0.05, K) == (hits[0].u, hits[0].v)
    assert pixel_from_ray_on_plane(np.zeros(3), -p, 0.05, K) is None
    assert ray_mesh_hit(plane_mesh(), np.zeros(3), np.array([0, 0, -1.0])) is None


# -- panel text ---------------------------------------------------------------------------------------
def test_measurement_panel_shows_every_number_with_uncertainty_and_status():
    from woundview.ui.presentation import measurement_html, qr_image

    q = Quality()
    q.downgrade("low_confidence", "registration RMSE 3.1 mm")
    m = Measurements(
        perimeter_mm=123.4,
        area_mm2=987.6,
        length_mm=45.6,
        width_mm=23.4,
        max_depth_mm=5.6,
        mean_depth_mm=2.1,
        volume_mm3=2345.0,
        box_length_mm=46.0,
        box_width_mm=24.0,
        box_depth_mm=6.0,
        uncertainty={"area_mm2": 12.3, "perimeter_mm": 1.2},
        quality=q,
    )
    rv = standin_view(standin_measure(Capture([synthetic_frame(0), synthetic_frame(1)], K)))
    rv.measurements = m
    h = measurement_html(rv, "1 — automatic", 2.34)
    for s in (
        "9.88 ± 0.12",
        "988 ± 12",
        "123.4 ± 1.2",
        "45.6",
        "23.4",
        "5.6",
        "2.35",
        "4.6 × 2.3 × 0.6 cm",
        "Low confidence",
        "registration RMSE 3.1 mm",
        "processing 2.3 s",
    ):
        assert s in h, s
    rejected = Measurements(area_mm2=1.0, quality=Quality("rejected", ["no wound"]))
    rv.measurements = rejected
    assert "Rejected" in measurement_html(rv, "1", None) and "—" in measurement_html(rv, "1", None)

    import cv2

    url = "https://10.0.0.5:8081/?k=abcdefghijklmnop"
    text, _, _ = cv2.QRCodeDetector().detectAndDecode(qr_image(url))
    assert text == url


# -- identifiers: one rule for the field's hint, Save and the store -----------------------------------
def test_one_identifier_rule_for_the_field_save_and_the_store(tmp_path):
    from woundview.errors import InputError
    from woundview.records import open_store
    from woundview.records.identifiers import check_identifier, identifier_problem

    assert "no spaces" in identifier_problem("left heel") and "'left-heel'" in identifier_problem("left heel")
    assert AppController.identifier_hint("left heel") == identifier_problem("left heel")
    assert AppController.identifier_hint("") == ""  # an empty field is not shouted at while typing
    assert AppController.identifier_hint("left-heel") == ""
    for good in ("left-heel", "P-001", "W1", "a.b_c", "x" * 64, "  padded  "):
        assert identifier_problem(good) is None and check_identifier("id", good) == good.strip()
    for bad in ("", "left heel", "-x", ".hidden", "_x", "../etc", "a/b", "x" * 65, "é1", "a;b"):
        assert identifier_problem(bad) is not None, bad
        with pytest.raises(InputError):
            check_identifier("id", bad)
    # the controller and the store accept exactly the same strings (they differed before: "_x" was the store's)
    with open_store(tmp_path / "data") as store:
        for value in ("left-heel", "_x", "-x", "left heel", "P-7"):
            try:
                AppController.check_identifier("patient identifier", value)
                app_ok = True
            except InputError:
                app_ok = False
            try:
                store.create_patient(pseudonym=value)
                store_ok = True
            except InputError:
                store_ok = False
            assert app_ok == store_ok, value
