"""The shipped model on images with no wound: an empty or near-empty mask, never a confident wound
(issue 12's bad input; the full measurement of 70 such images is scripts/eval_false_positives.py)."""

from pathlib import Path

import numpy as np
import pytest

from woundview.segmentation import Segmenter

#: a "wound" covering more than this fraction of the frame is a false positive
FP_FRACTION = 0.01


@pytest.fixture(scope="module")
def seg():
    return Segmenter()


def _no_wound_images():
    import cv2

    rng = np.random.default_rng(12)
    H, W = 480, 640
    yy, xx = np.mgrid[:H, :W].astype(np.float32)
    wall = np.array([236, 232, 222], np.float32) * (1.0 - 0.3 * xx / W)[..., None] + rng.normal(0, 2.5, (H, W, 3))
    grain = cv2.resize(
        rng.integers(0, 256, (H // 16, W // 16, 3)).astype(np.uint8), (W, H), interpolation=cv2.INTER_CUBIC
    )
    flat = lambda c: np.clip(np.array(c, np.float32) + rng.normal(0, 3, (H, W, 3)), 0, 255)  # noqa: E731
    return {
        "uniform noise": rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
        "gaussian noise": np.clip(rng.normal(128, 60, (H, W, 3)), 0, 255).astype(np.uint8),
        "coarse colour noise": grain,
        "flat grey": flat((128, 128, 130)).astype(np.uint8),
        "flat skin": flat((190, 140, 105)).astype(np.uint8),
        "flat red": flat((180, 40, 40)).astype(np.uint8),
        "white wall": np.clip(wall, 0, 255).astype(np.uint8),
    }


@pytest.mark.parametrize("name", list(_no_wound_images()))
def test_no_confident_wound_on_synthetic_images(seg, name):
    rgb = _no_wound_images()[name]
    r = seg.segment(rgb)
    assert r.area_px / r.mask.size <= FP_FRACTION, (name, r.area_px / r.mask.size)


@pytest.mark.slow
def test_phantom_skin_away_from_the_wound(seg, phantom_factory):
    """Skin without a wound (a crop of a phantom frame away from the wound) gives no wound; the whole
    frame, wound included, does (so the model is not simply answering "nothing")."""
    import cv2

    from woundview.io import read_mask
    from woundview.sources import read_capture

    folder = phantom_factory("pis4", frames=2, seed=0)
    cap = read_capture(folder)
    f = cap.frames[0]
    gt = read_mask(Path(folder) / "gt" / "masks" / f"{f.name}.png", f.shape)
    bad = cv2.dilate(gt.astype(np.uint8), np.ones((49, 49), np.uint8)) > 0
    H, W = gt.shape
    crops = [
        (y, x)
        for y in range(0, H - 192 + 1, 16)
        for x in range(0, W - 256 + 1, 16)
        if not bad[y : y + 192, x : x + 256].any()
    ]
    assert crops, "no wound-free 256x192 crop in the frame"
    y, x = crops[len(crops) // 2]
    r = seg.segment(np.ascontiguousarray(f.color[y : y + 192, x : x + 256]))
    assert r.area_px / r.mask.size <= FP_FRACTION
    whole = seg.segment(f.color).mask
    assert 2 * (whole & gt).sum() / (whole.sum() + gt.sum()) > 0.8


def _one_sided_model(tmp: Path) -> Path:
    """A tiny ONNX model that calls the red channel a wound on the left half of its input only: a "wound" the
    mirrored pass does not see (what a model fooled by texture does), whatever the shipped model makes of it."""
    import json

    import onnx
    from onnx import TensorProto, helper

    left = np.zeros((1, 1, 64, 64), np.float32)
    left[..., :32] = 1.0
    nodes = [
        helper.make_node("Slice", ["image", "s0", "s1", "ax"], ["red"]),
        helper.make_node("Mul", ["red", "left"], ["out"]),
    ]
    inits = [
        helper.make_tensor("s0", TensorProto.INT64, [1], [0]),
        helper.make_tensor("s1", TensorProto.INT64, [1], [1]),
        helper.make_tensor("ax", TensorProto.INT64, [1], [1]),
        helper.make_tensor("left", TensorProto.FLOAT, list(left.shape), left.ravel().tolist()),
    ]
    graph = helper.make_graph(
        nodes,
        "one-sided",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, ["N", 3, 64, 64])],
        [helper.make_tensor_value_info("out", TensorProto.FLOAT, ["N", 1, 64, 64])],
        initializer=inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    path = tmp / "one-sided.onnx"
    onnx.save(model, str(path))
    path.with_name(path.name + ".json").write_text(
        json.dumps(
            {
                "input_size": [64, 64],
                "output": "probability",
                "threshold": 0.3,
                "flip": True,
                "mean": [0, 0, 0],
                "std": [1, 1, 1],
            }
        )
    )
    return path


def _red_patch_on_the_left() -> np.ndarray:
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[...] = (20, 40, 120)
    rgb[160:320, 80:240] = (250, 30, 40)
    return rgb


def test_evidence_test_drops_a_region_the_mirrored_pass_does_not_see(tmp_path):
    """A region the bare model marks (its two passes averaged: p ≈ 0.49 over 0.3) but its mirrored pass does not: the default
    evidence test drops it, and says why."""
    model = _one_sided_model(tmp_path)
    rgb = _red_patch_on_the_left()
    bare = Segmenter(model, reject=None).segment(rgb, crop="none")
    assert bare.area_px / bare.mask.size > 0.05
    r = Segmenter(model).segment(rgb, crop="none")
    assert r.area_px / r.mask.size <= FP_FRACTION
    assert r.rejected and all(e["both_probability"] < 0.85 for e in r.rejected)
    assert all(e["contrast"] >= 4.0 for e in r.rejected)  # the colour alone would have kept it


def test_region_evidence_of_a_painted_disc():
    """A flat red disc on flat skin with a known probability map: the ring/inside colours give the analytic
    ΔE, the core probability is that of both passes (p − |Δp|/2), and the rule keeps or drops it."""
    import cv2

    from woundview.segmentation import RejectRule, region_evidence
    from woundview.segmentation.masks import _components

    H, W = 200, 240
    yy, xx = np.mgrid[:H, :W]
    disc = np.hypot(xx - 120, yy - 100) < 30
    skin, wound = np.array([200, 150, 120], np.uint8), np.array([170, 40, 50], np.uint8)
    rgb = np.where(disc[..., None], wound, skin).astype(np.uint8)
    p = np.where(disc, 0.9, 0.05).astype(np.float32)
    diff = np.where(disc, 0.2, 0.0).astype(np.float32)
    labels, comps = _components(disc)
    (e,) = region_evidence(rgb, labels, comps, p, diff)
    lab = cv2.cvtColor((np.stack([wound, skin])[None] / 255.0).astype(np.float32), cv2.COLOR_RGB2LAB)[0]
    assert e["contrast"] == pytest.approx(float(np.linalg.norm(lab[0] - lab[1])), abs=0.05)
    assert e["contrast"] > 30
    assert e["both_probability"] == pytest.approx(0.9 - 0.1, abs=1e-4)
    assert e["mean_probability"] == pytest.approx(0.9, abs=1e-4)
    assert e["area_fraction"] == pytest.approx(disc.sum() / disc.size, abs=1e-6)
    assert RejectRule(0.75, 4.0).passes(e) and not RejectRule(0.85, 4.0).passes(e)
    # the same disc painted in the skin's colour: no contrast, dropped whatever the model says
    (e2,) = region_evidence(np.broadcast_to(skin, rgb.shape).copy(), labels, comps, p, diff)
    assert e2["contrast"] == pytest.approx(0.0, abs=1e-3) and not RejectRule(0.0, 4.0).passes(e2)


def test_cli_keep_unsure_keeps_what_the_evidence_test_drops(tmp_path):
    import json

    import cv2
    from click.testing import CliRunner

    from woundview.cli import main

    model = _one_sided_model(tmp_path)
    img = tmp_path / "patch.png"
    cv2.imwrite(str(img), _red_patch_on_the_left()[..., ::-1])
    out = {}
    for flag in ([], ["--keep-unsure"]):
        r = CliRunner().invoke(
            main,
            [
                "segment",
                str(img),
                "--model",
                str(model),
                "--crop",
                "none",
                "--out",
                str(tmp_path / f"out{len(flag)}"),
                "--json",
                *flag,
            ],
        )
        assert r.exit_code == 0, r.output
        out[bool(flag)] = json.loads(r.output)["images"][0]
    assert out[True]["wound_fraction"] > 0.05
    assert out[False]["wound_fraction"] <= FP_FRACTION and out[False]["rejected_regions"] >= 1
    assert out[True]["rejected_regions"] == 0
    assert out[False]["regions"] == []  # nothing kept, nothing to describe
