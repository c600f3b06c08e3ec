"""RealSense sources: recordings written with the real pyrealsense2, and a live camera through the substitute.

Captures are built here from numpy (a tilted, textured plane) so these tests
do not depend on the phantom.  The truth of every check is the numpy input.
"""

from __future__ import annotations

import logging
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from woundview.errors import CaptureError, DeviceError, InputError
from woundview.io import write_mask
from woundview.sources import open_source, read_capture
from woundview.sources._fake_rs import FakeRealSense
from woundview.sources.realsense import (
    LiveRealSenseSource,
    RecordingSource,
    StreamInterrupted,
    write_recording,
)
from woundview.sources.realsense.recorder import _write_db3
from woundview.types import CameraIntrinsics, Capture, RGBDFrame

W, H = 320, 240
K = CameraIntrinsics(W, H, 300.0, 302.0, 159.5, 119.5)
HOLE = (slice(100, 110), slice(150, 162))  # no depth reading here in the input


def plane_depth_m(K: CameraIntrinsics, z0: float = 0.45, a: float = 0.25, b: float = 0.1) -> np.ndarray:
    """Depth of the plane z = z0 + a·x + b·y (camera frame, metres) seen by the pinhole K."""
    v, u = np.mgrid[0 : K.height, 0 : K.width]
    return (z0 / (1.0 - a * (u - K.cx) / K.fx - b * (v - K.cy) / K.fy)).astype(np.float32)


def make_capture(n: int = 5, *, noise_m: float = 0.0, seed: int = 0, depth_scale: float = 1000.0) -> Capture:
    rng = np.random.default_rng(seed)
    truth = plane_depth_m(K)
    frames = []
    for i in range(n):
        z = truth + rng.normal(0.0, noise_m, truth.shape).astype(np.float32) if noise_m else truth.copy()
        z = (np.round(z * depth_scale) / depth_scale).astype(np.float32)  # on the depth-unit grid
        z[HOLE] = 0.0
        color = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)  # texture: every pixel differs
        frames.append(RGBDFrame(color, z, index=i, timestamp_s=10.0 + i / 30.0))
    return Capture(frames, K, depth_scale=depth_scale, device={"name": "test camera", "serial_number": "1234"})


@pytest.fixture(scope="module")
def capture() -> Capture:
    return make_capture()


@pytest.fixture(scope="module")
def recording(tmp_path_factory, capture):
    return write_recording(capture, tmp_path_factory.mktemp("rec") / "capture.db3")


@pytest.fixture(scope="module")
def played(recording):
    return RecordingSource(recording, filters=False).read_capture()


# ------------------------------------------------------------------------------------------ recordings


def test_written_recording_is_complete_and_leaves_no_partial_file(recording):
    assert recording.is_file() and recording.stat().st_size > 0
    assert sorted(p.name for p in recording.parent.iterdir()) == ["capture.db3"]


def test_playback_without_filters_gives_back_the_frames(capture, played):
    assert len(played) == len(capture)
    assert played.intrinsics == capture.intrinsics
    assert played.source_kind == "recording" and played.complete
    assert played.depth_scale == pytest.approx(1000.0)
    for a, b in zip(capture.frames, played.frames):
        assert b.index == a.index and b.name == f"{a.index:06d}"
        assert np.array_equal(b.color, a.color)
        assert np.abs(b.depth_m - a.depth_m).max() <= 1.0 / capture.depth_scale + 1e-6
        assert b.timestamp_s == pytest.approx(a.timestamp_s, abs=1e-6)
        assert np.array_equal(b.depth_m == 0, a.depth_m == 0)


def test_recording_metadata(recording, played):
    src = RecordingSource(recording, filters=False)
    assert src.kind == "recording"
    assert src.intrinsics == K
    assert src.frame_count == 5
    assert src.metadata["name"] == "test camera"
    assert src.metadata["serial_number"] == "1234"
    assert src.metadata["recording"] == str(recording)
    assert played.device["name"] == "test camera"


def test_iterating_a_recording_twice_gives_the_same_frames(recording):
    src = RecordingSource(recording, filters=False)
    first = [f.color[0, 0].tolist() for f in src]
    second = [f.color[0, 0].tolist() for f in src]
    assert first == second and len(first) == 5


def test_max_frames(recording):
    assert len(RecordingSource(recording, filters=False).read_capture(max_frames=2)) == 2


def test_filters_smooth_fill_holes_and_keep_the_surface(tmp_path):
    noisy = make_capture(4, noise_m=0.0015, seed=3)
    path = write_recording(noisy, tmp_path / "noisy.db3")
    raw = RecordingSource(path, filters=False).read_capture()
    filtered = RecordingSource(path, filters=True).read_capture()
    assert len(filtered) == len(raw) == 4
    truth = plane_depth_m(K)
    inner = (slice(20, -20), slice(20, -20))
    for r, f in zip(raw.frames, filtered.frames):
        assert (r.depth_m[HOLE] == 0).all()
        assert (f.depth_m[HOLE] > 0).all(), "hole filling left the hole"
        assert f.valid_depth_fraction() >= r.valid_depth_fraction()
        err_raw = (r.depth_m - truth)[inner][r.depth_m[inner] > 0]
        err_f = (f.depth_m - truth)[inner][r.depth_m[inner] > 0]
        assert abs(np.mean(err_f)) < 0.5e-3, "the filters bias the surface"  # in z16 it is +4 mm
        assert np.std(err_f) < 0.8 * np.std(err_raw), "the spatial/temporal filters did not smooth"
        assert np.percentile(np.abs(err_f), 99) < 4e-3
        assert np.abs(f.depth_m[HOLE] - truth[HOLE]).max() < 0.01
    # open_source/read_capture pass the switch through (filters on by default): the frames themselves
    assert open_source(path).filters is True and open_source(path, filters=False).filters is False
    assert np.array_equal(read_capture(path, filters=False).frames[1].depth_m, raw.frames[1].depth_m)
    assert np.array_equal(read_capture(path).frames[1].depth_m, filtered.frames[1].depth_m)


def test_depth_from_a_separate_depth_camera_is_aligned_to_colour(tmp_path):
    # a D435-like layout: depth camera 15 mm to the side of the colour camera, other focal length
    Kd = CameraIntrinsics(W, H, 280.0, 280.0, 161.0, 118.0)
    t = np.array([0.015, 0.0, 0.0])  # T_color_depth: p_color = p_depth + t
    T = np.eye(4)
    T[:3, 3] = t
    z0, a = 0.45, 0.25  # plane z = z0 + a·x in the colour frame → z = (z0 + a·t_x) + a·x_d in the depth frame
    zd = plane_depth_m(Kd, z0 + a * t[0], a, 0.0)
    units = [np.round(zd * 1000).astype(np.uint16)] * 3
    colors = [np.full((H, W, 3), 90 + 10 * i, np.uint8) for i in range(3)]
    path = _write_db3(
        tmp_path / "aligned.db3",
        colors,
        units,
        [0.0, 1 / 30, 2 / 30],
        K,
        0.001,
        {"name": "two-camera test"},
        depth_K=Kd,
        T_color_depth=T,
    )
    src = RecordingSource(path, filters=False)
    assert src.intrinsics == K  # the colour stream's intrinsics
    cap = src.read_capture()
    truth = plane_depth_m(K, z0, a, 0.0)
    d = cap.frames[0].depth_m
    valid = d > 0
    assert valid.mean() > 0.8
    assert np.median(np.abs(d[valid] - truth[valid])) < 1.5e-3
    # without alignment the depth image would be far off in the colour camera
    assert np.median(np.abs(zd - truth)) > 3e-3


def test_masks_beside_a_recording_are_loaded(tmp_path, capture):
    path = write_recording(capture, tmp_path / "capture.db3")
    mask = np.zeros((H, W), bool)
    mask[50:80, 60:120] = True
    write_mask(tmp_path / "masks" / "000002.png", mask)
    cap = RecordingSource(path, filters=False).read_capture()
    assert list(cap.masks) == [2]
    assert np.array_equal(cap.masks[2], mask)


def test_open_source_dispatches_recordings(recording):
    src = open_source(recording, filters=False)
    assert isinstance(src, RecordingSource) and src.filters is False
    assert len(read_capture(recording, filters=False)) == 5


def test_write_recording_rejects_bad_requests(tmp_path, capture):
    with pytest.raises(InputError, match=r"\.db3"):
        write_recording(capture, tmp_path / "x.bag")
    with pytest.raises(InputError, match="no frames"):
        write_recording(Capture([], K), tmp_path / "x.db3")
    assert not (tmp_path / "x.db3").exists()


# ------------------------------------------------------------------------------------------ bad recordings


def test_missing_recording(tmp_path):
    p = tmp_path / "nothere.db3"
    with pytest.raises(CaptureError, match="nothere.db3.*not found"):
        RecordingSource(p)
    with pytest.raises(CaptureError, match="nothere.db3"):
        read_capture(p)


@pytest.mark.parametrize("fraction", [0.5, 0.97, 0.02])
def test_truncated_recording(tmp_path, recording, fraction):
    data = recording.read_bytes()
    p = tmp_path / "cut.db3"
    p.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(CaptureError, match=r"cut\.db3.*(damaged|truncated)"):
        RecordingSource(p).read_capture()


def test_corrupt_and_empty_recordings(tmp_path):
    rng = np.random.default_rng(1)
    garbage = rng.integers(0, 256, 50_000, dtype=np.uint8).tobytes()
    (tmp_path / "garbage.db3").write_bytes(garbage)
    (tmp_path / "garbage.bag").write_bytes(garbage)
    (tmp_path / "empty.db3").write_bytes(b"")
    with pytest.raises(CaptureError, match=r"garbage\.db3"):
        RecordingSource(tmp_path / "garbage.db3")
    with pytest.raises(CaptureError, match=r"garbage\.bag.*ros reader"):
        RecordingSource(tmp_path / "garbage.bag")
    with pytest.raises(CaptureError, match=r"empty\.db3.*empty"):
        RecordingSource(tmp_path / "empty.db3")


def test_recording_of_a_folder(tmp_path):
    d = tmp_path / "looks.db3"
    d.mkdir()
    with pytest.raises(CaptureError, match="looks.db3.*not a file"):
        RecordingSource(d)


@pytest.mark.parametrize("streams,missing", [(("depth",), "colour"), (("color",), "depth")])
def test_recording_without_a_stream(tmp_path, capture, streams, missing):
    f = capture.frames[0]
    path = _write_db3(
        tmp_path / "one.db3",
        [f.color],
        [np.round(f.depth_m * 1000).astype(np.uint16)],
        [0.0],
        K,
        0.001,
        {"name": "one stream"},
        streams=streams,
    )
    with pytest.raises(CaptureError, match=rf"one\.db3.*no {missing}"):
        RecordingSource(path)


def test_all_zero_depth(tmp_path, capture):
    zero = Capture(
        [RGBDFrame(f.color, np.zeros_like(f.depth_m), f.index, f.timestamp_s) for f in capture.frames[:2]], K
    )
    path = write_recording(zero, tmp_path / "zero.db3")
    with pytest.raises(CaptureError, match=r"zero\.db3.*all zeros"):
        RecordingSource(path).read_capture()


# ------------------------------------------------------------------------------------------ CLI


def test_cli_info_on_a_recording(recording):
    from woundview.cli import main

    r = CliRunner().invoke(main, ["info", "--no-filters", "--json", str(recording)])
    assert r.exit_code == 0, r.output
    import json

    d = json.loads(r.stdout)
    assert d["source_kind"] == "recording" and d["frames"] == 5 and d["resolution"] == [W, H]
    assert d["intrinsics"]["fx"] == pytest.approx(K.fx)


def test_cli_info_on_a_bad_recording_is_one_line(tmp_path, recording):
    bad = tmp_path / "bad.db3"
    bad.write_bytes(recording.read_bytes()[:100_000])
    r = subprocess.run(
        [sys.executable, "-m", "woundview", "info", str(bad)], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and "bad.db3" in lines[0], r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""


# ------------------------------------------------------------------------------------------ live camera


def live(capture, *, filters=False, warmup_frames=0, **script):
    fake = FakeRealSense(capture, **script)
    return fake, LiveRealSenseSource(
        pipeline_factory=fake, filters=filters, warmup_frames=warmup_frames, width=W, height=H
    )


def test_live_capture_through_the_substitute(capture):
    fake, src = live(capture)
    assert src.kind == "realsense" and src.intrinsics == K
    assert src.metadata["usb_type"].startswith("3") and "D435" in src.metadata["name"]
    cap = src.read_capture(max_frames=7)  # more than the capture holds: it loops
    assert cap.complete and len(cap) == 7
    assert [f.index for f in cap.frames] == list(range(7))
    for f in cap.frames:
        want = capture.frames[f.index % len(capture)]
        assert np.array_equal(f.color, want.color)
        assert np.abs(f.depth_m - want.depth_m).max() <= 1e-3 + 1e-6
    assert fake.pipelines[0].stopped
    requested = {(w, h, fps) for _, w, h, _, fps in fake.pipelines[0].config.streams}
    assert requested == {(W, H, 30)}


def test_live_defaults_are_the_d435s():
    fake = FakeRealSense(make_capture(1))
    with pytest.raises(DeviceError, match="640x480.*30 fps"):  # the substitute only has 320x240
        LiveRealSenseSource(pipeline_factory=fake)
    assert {(w, h, fps) for _, w, h, _, fps in fake.pipelines[0].config.streams} == {(640, 480, 30)}


def test_live_with_filters_and_warmup(capture):
    _, src = live(capture, filters=True, warmup_frames=2)
    cap = src.read_capture(max_frames=3)
    assert len(cap) == 3 and cap.frames[0].index == 0
    assert np.array_equal(cap.frames[0].color, capture.frames[2].color)  # two frames dropped at the start
    assert (cap.frames[0].depth_m[HOLE] > 0).all()


def test_live_streaming_iterator(capture):
    fake, src = live(capture)
    it = iter(src)
    got = [next(it) for _ in range(3)]
    src.close()
    assert [f.index for f in got] == [0, 1, 2]
    assert fake.pipelines[0].stopped


def test_no_device_connected(capture):
    with pytest.raises(DeviceError, match="no RealSense camera.*No device connected"):
        live(capture, no_device=True)


def test_couldnt_resolve_requests(capture):
    with pytest.raises(DeviceError, match="Couldn't resolve requests.*USB 3"):
        live(capture, resolve_fails=True)


def test_usb2_link_is_refused_or_warned(capture, caplog):
    fake = FakeRealSense(capture, usb_type="2.1")
    with pytest.raises(DeviceError, match="USB 2.1 link.*USB 3"):
        LiveRealSenseSource(pipeline_factory=fake, width=W, height=H, warmup_frames=0)
    assert fake.pipelines[0].stopped
    with caplog.at_level(logging.WARNING, logger="woundview.sources.realsense"):
        src = LiveRealSenseSource(pipeline_factory=fake, width=W, height=H, warmup_frames=0, allow_usb2=True)
    assert any("USB 2.1" in r.getMessage() for r in caplog.records)
    assert len(src.read_capture(max_frames=2)) == 2


def test_unplugged_mid_stream_is_never_complete(capture):
    fake, src = live(capture, timeout_after=3)
    with pytest.raises(StreamInterrupted, match="Frame didn't arrive within 5000.*after 3 of 10") as ei:
        src.read_capture(max_frames=10)
    assert isinstance(ei.value, DeviceError)
    partial = ei.value.partial
    assert partial is not None and partial.complete is False and len(partial) == 3
    assert fake.pipelines[0].stopped


def test_unplugged_before_the_first_frame(capture):
    _, src = live(capture, timeout_after=0)
    with pytest.raises(StreamInterrupted) as ei:
        src.read_capture(max_frames=4)
    assert ei.value.partial is None


def test_recording_a_live_capture(tmp_path, capture):
    out = tmp_path / "live.db3"
    fake = FakeRealSense(capture)
    src = LiveRealSenseSource(pipeline_factory=fake, width=W, height=H, warmup_frames=0, filters=False, record_to=out)
    cap = src.read_capture(max_frames=4)
    assert cap.complete and out.is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["live.db3"]
    back = RecordingSource(out, filters=False).read_capture()
    assert len(back) == 4
    assert all(np.array_equal(a.color, b.color) for a, b in zip(cap.frames, back.frames))


def test_interrupted_recording_is_not_kept_under_its_name(tmp_path, capture):
    out = tmp_path / "live.db3"
    fake = FakeRealSense(capture, timeout_after=2)
    src = LiveRealSenseSource(pipeline_factory=fake, width=W, height=H, warmup_frames=0, record_to=out)
    with pytest.raises(StreamInterrupted, match="incomplete"):
        src.read_capture(max_frames=5)
    assert not out.exists()
    assert src.incomplete_recording == tmp_path / "live.incomplete.db3"
    assert len(RecordingSource(src.incomplete_recording, filters=False).read_capture()) == 2


def test_record_to_must_be_db3(tmp_path, capture):
    with pytest.raises(InputError, match=r"\.db3"):
        LiveRealSenseSource(pipeline_factory=FakeRealSense(capture), record_to=tmp_path / "x.bag")
    with pytest.raises(InputError, match="does not exist"):
        LiveRealSenseSource(pipeline_factory=FakeRealSense(capture), record_to=tmp_path / "no" / "x.db3")


def test_stale_frames_are_dropped(capture):
    _, src = live(capture, stale_after=2, stale_repeats=3)
    cap = src.read_capture(max_frames=4)
    assert cap.complete
    want = [capture.frames[i].color for i in range(4)]
    assert all(np.array_equal(f.color, w) for f, w in zip(cap.frames, want)), "a repeated frame was kept"


def test_too_many_stale_frames_fail(capture):
    _, src = live(capture, stale_after=2, stale_repeats=100)
    with pytest.raises(StreamInterrupted, match="stale") as ei:
        src.read_capture(max_frames=10)
    assert ei.value.partial is not None and not ei.value.partial.complete and len(ei.value.partial) == 2
