"""Capture folders (Open3D layout): the shared real data, round trips and every bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from woundview.errors import CaptureError
from woundview.io import write_color, write_depth_u16, write_mask
from woundview.sources import open_source, read_capture
from woundview.sources.folder import FolderSource, write_capture_folder
from woundview.types import CameraIntrinsics, Capture, RGBDFrame


def _make_capture(n=3, h=24, w=32, seed=0) -> Capture:
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n):
        color = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        depth = (rng.integers(300, 600, (h, w)) / 1000.0).astype(np.float32)
        depth[0, :3] = 0
        frames.append(RGBDFrame(color, depth, index=i, name=f"{i:05d}"))
    masks = {0: np.zeros((h, w), bool)}
    masks[0][5:9, 6:12] = True
    return Capture(frames, CameraIntrinsics(w, h, 30.0, 31.0, 15.5, 11.5), masks=masks)


@pytest.fixture
def folder(tmp_path) -> Path:
    out = tmp_path / "cap"
    write_capture_folder(_make_capture(), out)
    (out / "gt").mkdir()  # any other sub-folder is ignored
    return out


def test_reads_open3d_rgbd(open3d_rgbd):
    cap = read_capture(open3d_rgbd)
    assert len(cap) == 5 and cap.source_kind == "folder"
    assert (cap.intrinsics.fx, cap.intrinsics.cx, cap.intrinsics.cy) == (525.0, 319.5, 239.5)
    f = cap.frames[0]
    assert f.color.dtype == np.uint8 and f.depth_m.dtype == np.float32 and f.index == 0 and f.name == "00000"
    # millimetre PNGs → metres: a living-room scene is a few metres deep
    assert 0.5 < np.median(f.depth_m[f.depth_m > 0]) < 4.0
    assert [fr.index for fr in cap.frames] == list(range(5))


def test_colour_is_rgb_not_bgr(tmp_path):
    cap = _make_capture(1)
    cap.frames[0].color[:] = (200, 10, 10)  # red in RGB
    write_capture_folder(cap, tmp_path / "c")
    back = read_capture(tmp_path / "c")
    assert tuple(back.frames[0].color[0, 0]) == (200, 10, 10)


def test_reads_livingroom(livingroom60):
    src = open_source(livingroom60)
    assert isinstance(src, FolderSource) and src.frame_count == 60


def test_round_trip_exact(folder):
    ref = _make_capture()
    cap = read_capture(folder)
    assert len(cap) == len(ref)
    for a, b in zip(cap.frames, ref.frames):
        np.testing.assert_array_equal(a.color, b.color)
        np.testing.assert_allclose(a.depth_m, b.depth_m, atol=1e-6)
    assert set(cap.masks) == {0} and cap.masks[0].sum() == ref.masks[0].sum()
    assert cap.intrinsics == ref.intrinsics


def test_depth_scale_key(folder):
    intr = json.loads((folder / "camera_intrinsic.json").read_text())
    intr["depth_scale"] = 5000.0  # 0.2 mm units
    (folder / "camera_intrinsic.json").write_text(json.dumps(intr))
    cap = read_capture(folder)
    ref = _make_capture()
    np.testing.assert_allclose(cap.frames[1].depth_m, ref.frames[1].depth_m * 1000 / 5000, rtol=1e-6)


@pytest.mark.parametrize(
    "breakage, message",
    [
        ("missing", "no such capture"),
        ("empty", "missing the 'color/' folder"),
        ("no_color_files", "no colour images"),
        ("count", "3 colour images but 2 depth images"),
        ("size", "depth is 16x24"),
        ("unreadable", "not a readable image"),
        ("depth_8bit", "16-bit depth"),
        ("no_intrinsics", "missing camera intrinsics"),
        ("bad_json", "not valid JSON"),
        ("bad_matrix", "has 4 numbers, expected 9"),
        ("bad_scale", "depth_scale"),
        ("zero_depth", "all zeros"),
        ("bad_mask_size", "mask is"),
    ],
)
def test_bad_folders(tmp_path, folder, breakage, message):
    target = folder
    if breakage == "missing":
        target = tmp_path / "nope"
    elif breakage == "empty":
        target = tmp_path / "empty"
        target.mkdir()
    elif breakage == "no_color_files":
        for p in (folder / "color").iterdir():
            p.unlink()
    elif breakage == "count":
        sorted((folder / "depth").iterdir())[-1].unlink()
    elif breakage == "size":
        write_depth_u16(folder / "depth" / "00001.png", np.ones((24, 16), np.uint16))
    elif breakage == "unreadable":
        (folder / "color" / "00001.png").write_bytes(b"not a png")
    elif breakage == "depth_8bit":
        write_color(folder / "depth" / "00001.png", np.zeros((24, 32, 3), np.uint8))
    elif breakage == "no_intrinsics":
        (folder / "camera_intrinsic.json").unlink()
    elif breakage == "bad_json":
        (folder / "camera_intrinsic.json").write_text("{width: 3")
    elif breakage == "bad_matrix":
        (folder / "camera_intrinsic.json").write_text(
            json.dumps({"width": 32, "height": 24, "intrinsic_matrix": [1, 0, 0, 1]})
        )
    elif breakage == "bad_scale":
        d = json.loads((folder / "camera_intrinsic.json").read_text())
        d["depth_scale"] = -3
        (folder / "camera_intrinsic.json").write_text(json.dumps(d))
    elif breakage == "zero_depth":
        for p in (folder / "depth").iterdir():
            write_depth_u16(p, np.zeros((24, 32), np.uint16))
    elif breakage == "bad_mask_size":
        write_mask(folder / "masks" / "00000.png", np.ones((10, 10), bool))
    with pytest.raises(CaptureError, match=message):
        read_capture(target)


def _cli(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "woundview", *args], capture_output=True, text=True, cwd=cwd, timeout=120
    )


def test_cli_info_real_data(open3d_rgbd):
    r = _cli("info", str(open3d_rgbd))
    assert r.returncode == 0, r.stderr
    assert "frames:        5" in r.stdout and "fx=525.00" in r.stdout
    r = _cli("info", str(open3d_rgbd), "--json")
    d = json.loads(r.stdout)
    assert d["frames"] == 5 and d["resolution"] == [640, 480] and d["depth_scale_units_per_m"] == 1000.0
    assert 0.8 < d["valid_depth_fraction"]["mean"] <= 1.0


def test_cli_bad_input_is_one_line_exit_1(tmp_path, folder):
    (folder / "camera_intrinsic.json").write_text("garbage")
    r = _cli("info", str(folder))
    assert r.returncode == 1
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "camera_intrinsic.json" in lines[0] and "JSON" in lines[0]


def test_cli_bad_usage_exit_2():
    r = _cli("info")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    r = _cli("no-such-command")
    assert r.returncode == 2


def test_frames_are_read_when_first_used(folder, monkeypatch):
    """A capture folder's images are decoded only for the frames used (measure of a 300-frame sweep uses ~45);
    a file damaged past its PNG header is reported, naming it, when its frame is first used."""
    import woundview.sources.folder as sf

    read = []
    real = sf.read_color
    monkeypatch.setattr(sf, "read_color", lambda p: read.append(p.name) or real(p))
    cap = read_capture(folder)  # reads the first frame only: is there any depth at all
    assert read == ["00000.png"] and len(cap) == 3 and cap.frames[2].shape == (24, 32) and cap.frames[2].name == "00002"
    ref = _make_capture()
    np.testing.assert_array_equal(cap.frames[2].color, ref.frames[2].color)
    assert cap.frames[2].color is cap.frames[2].color and read == ["00000.png", "00002.png"]
    png = (folder / "color" / "00001.png").read_bytes()
    (folder / "color" / "00001.png").write_bytes(png[:40])  # the header intact, the image data cut off
    cap = read_capture(folder)
    with pytest.raises(CaptureError, match="00001.png: not a readable image"):
        _ = cap.frames[1].color
