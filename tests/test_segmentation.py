"""Segmentation: pre/post-processing checked exactly with tiny ONNX models built here, bad inputs,
mask cleaning, the crop passes, captures, the CLI, and the shipped model on held-out FUSeg images.

The tiny models are built with onnx.helper (no torch): their outputs are simple functions of the
normalised input, so every expected mask below is derived by hand, not recorded from a run.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper  # noqa: E402

from woundview.errors import SegmentationError  # noqa: E402
from woundview.segmentation import (  # noqa: E402
    CleanRule,
    ModelSpec,
    Segmenter,
    capture_masks,
    clean_mask,
    default_model_path,
    parse_crop,
    read_rgb_image,
    segment_capture,
)
from woundview.segmentation import fill_holes as fill_holes_fn  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- tiny models


def _save(
    path: Path,
    nodes,
    out_shape,
    *,
    in_shape=("N", 3, "H", "W"),
    out_type=TensorProto.FLOAT,
    spec: dict | None = None,
    metadata: dict | None = None,
    initializers=(),
) -> Path:
    graph = helper.make_graph(
        nodes,
        "tiny",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, list(in_shape))],
        [helper.make_tensor_value_info("out", out_type, list(out_shape))],
        initializer=list(initializers),
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8  # onnxruntime 1.18+ reads IR 8; the helper's default may be newer
    for k, v in (metadata or {}).items():
        model.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    if spec is not None:
        Path(str(path) + ".json").write_text(json.dumps(spec))
    return path


PLAIN = {"mean": [0, 0, 0], "std": [1, 1, 1]}  # the network sees v/255


def identity_model(tmp: Path, **spec) -> Path:
    """Output = the normalised input, read as 3-class logits."""
    return _save(
        tmp / "identity.onnx",
        [helper.make_node("Identity", ["image"], ["out"])],
        ("N", 3, "H", "W"),
        spec={"input_size": [24, 32], "output": "logits", "wound_class": 0, **spec},
    )


def pooled_logits_model(tmp: Path, *, factor: int = 4, **spec) -> Path:
    """Output = the input averaged over factor×factor blocks: 3-class logits at 1/factor resolution."""
    node = helper.make_node("AveragePool", ["image"], ["out"], kernel_shape=[factor, factor], strides=[factor, factor])
    return _save(
        tmp / f"pool{factor}.onnx",
        [node],
        ("N", 3, "h", "w"),
        spec={"input_size": [64, 64], "output": "logits", **PLAIN, **spec},
    )


def mean_probability_model(tmp: Path, name: str = "meanprob.onnx", *, size=(64, 64), **spec) -> Path:
    """Output = the mean of the three (0..1) channels as a wound probability, N×1×H×W."""
    node = helper.make_node("ReduceMean", ["image"], ["out"], axes=[1], keepdims=1)
    return _save(
        tmp / name,
        [node],
        ("N", 1, "H", "W"),
        spec={"input_size": list(size), "output": "probability", "threshold": 0.5, **PLAIN, **spec},
    )


def mask_model(tmp: Path, **spec) -> Path:
    """Output = int64 (channel mean > 0.5), N×1×H×W: a model that outputs its mask directly."""
    half = helper.make_tensor("half", TensorProto.FLOAT, [], [0.5])
    nodes = [
        helper.make_node("ReduceMean", ["image"], ["m"], axes=[1], keepdims=1),
        helper.make_node("Greater", ["m", "half"], ["g"]),
        helper.make_node("Cast", ["g"], ["out"], to=TensorProto.INT64),
    ]
    return _save(
        tmp / "mask.onnx",
        nodes,
        ("N", 1, "H", "W"),
        out_type=TensorProto.INT64,
        initializers=[half],
        spec={"input_size": [64, 64], "output": "mask", "wound_class": 1, **PLAIN, **spec},
    )


def colour_noise(h: int, w: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


# ----------------------------------------------------------------------------- preprocessing


def test_preprocessing_resizes_and_normalises_in_channel_order(tmp_path):
    mean, std = [0.5, 0.4, 0.3], [0.2, 0.25, 0.5]
    seg = Segmenter(identity_model(tmp_path, mean=mean, std=std))
    rgb = colour_noise(24, 32)  # already the input size: no resampling, so the values are exact
    x = seg._run(rgb)
    assert x.shape == (1, 3, 24, 32)
    want = (rgb.astype(np.float32) / 255 - np.array(mean, np.float32)) / np.array(std, np.float32)
    np.testing.assert_allclose(x[0].transpose(1, 2, 0), want, rtol=0, atol=1e-6)


def test_preprocessing_bgr_reverses_channels(tmp_path):
    seg = Segmenter(identity_model(tmp_path, channel_order="BGR", **PLAIN))
    rgb = colour_noise(24, 32, seed=1)
    x = seg._run(rgb)[0]
    np.testing.assert_allclose(x[0], rgb[..., 2] / 255.0, atol=1e-6)  # first channel fed is blue
    np.testing.assert_allclose(x[2], rgb[..., 0] / 255.0, atol=1e-6)


def test_preprocessing_resizes_any_image_to_input_size(tmp_path):
    seg = Segmenter(identity_model(tmp_path, **PLAIN))
    # a 4x bigger image made of constant 4x4 blocks: area downscaling gives back the block values
    small = colour_noise(24, 32, seed=2)
    big = np.repeat(np.repeat(small, 4, axis=0), 4, axis=1)
    x = seg._run(big)
    assert x.shape == (1, 3, 24, 32)
    np.testing.assert_allclose(x[0].transpose(1, 2, 0), small / 255.0, atol=1e-6)


# ----------------------------------------------------------------------------- postprocessing


def two_colour_image(h: int, w: int, split: int, left=(200, 0, 55), right=(55, 0, 200)) -> np.ndarray:
    img = np.empty((h, w, 3), np.uint8)
    img[:, :split] = left
    img[:, split:] = right
    return img


@pytest.mark.parametrize("split_blocks", [3, 8, 11])
def test_logits_upsampling_puts_the_edge_between_pixel_centres(tmp_path, split_blocks):
    # 256² image → 64² input (area ÷4) → 16² logits (pool ÷4): one logit per 16×16 block.
    # R − B is +145/255 left of the split and −145/255 right of it; bilinear interpolation with
    # pixel centres aligned crosses zero half-way between the two low-res centres, which maps to
    # exactly the block boundary at full resolution (align_corners=True would move it).
    seg = Segmenter(pooled_logits_model(tmp_path, wound_class=0))
    img = two_colour_image(256, 256, 16 * split_blocks)
    mask, prob = seg.predict(img)
    assert mask.shape == (256, 256) and prob.shape == (256, 256)
    assert mask[:, : 16 * split_blocks].all()
    assert not mask[:, 16 * split_blocks :].any()
    # softmax probability of class 0 is exact at block centres far from the edge
    e = np.exp(np.array([200, 0, 55]) / 255.0)
    assert prob[8, 8] == pytest.approx(e[0] / e.sum(), abs=1e-5)


def test_logits_class_index_selects_the_wound_class(tmp_path):
    img = two_colour_image(128, 128, 64)
    seg2 = Segmenter(pooled_logits_model(tmp_path, wound_class=2))
    m2, _ = seg2.predict(img)
    assert not m2[:, :64].any() and m2[:, 64:].all()
    seg1 = Segmenter(pooled_logits_model(tmp_path, wound_class=1))  # green never wins: no wound
    r = seg1.segment(img, crop="none")
    assert r.empty and r.area_px == 0 and r.components == []


def test_flip_averaging_maps_back_to_the_image(tmp_path):
    # the pooled model is mirror-equivariant, so averaging with the mirrored run must change nothing;
    # an average without flipping back would blur left and right into one symmetric map
    img = two_colour_image(256, 256, 48)
    plain = Segmenter(pooled_logits_model(tmp_path, wound_class=0))
    flipped = Segmenter(pooled_logits_model(tmp_path, wound_class=0), flip=True)
    (m0, p0), (m1, p1) = plain.predict(img), flipped.predict(img)
    np.testing.assert_array_equal(m0, m1)
    np.testing.assert_allclose(p0, p1, atol=1e-6)
    assert not plain.flip
    assert Segmenter(pooled_logits_model(tmp_path, wound_class=0, flip=True)).flip  # the description asks for it


def test_probability_threshold(tmp_path):
    # channel mean runs 0..1 across columns; threshold t keeps the columns whose mean > t
    w = 64
    img = np.zeros((64, w, 3), np.uint8)
    vals = np.arange(w) * 4  # 0..252
    img[..., 0] = vals[None]
    img[..., 1] = vals[None]
    img[..., 2] = np.clip(vals[None] + 3, 0, 255)
    p_col = img[0].astype(np.float64).mean(axis=1) / 255
    for t in (0.3, 0.5, 0.7):
        seg = Segmenter(mean_probability_model(tmp_path, f"p{t}.onnx", threshold=t))
        mask, prob = seg.predict(img)
        np.testing.assert_allclose(prob[0], p_col, atol=1e-6)
        np.testing.assert_array_equal(mask[0], p_col > t)


def test_mask_output_is_upsampled_nearest(tmp_path):
    seg = Segmenter(mask_model(tmp_path))
    small = np.full((64, 64, 3), 30, np.uint8)
    small[10:30, 20:50] = (250, 200, 240)
    small[..., 1] += 1  # not grey
    big = np.repeat(np.repeat(small, 2, axis=0), 2, axis=1)
    mask, prob = seg.predict(big)
    assert prob is None and mask.shape == (128, 128)
    want = np.zeros((128, 128), bool)
    want[20:60, 40:100] = True
    np.testing.assert_array_equal(mask, want)


# ----------------------------------------------------------------------------- crop passes


def small_wound_frame(H=768, W=1024, box=(600, 300, 620, 322)):
    img = np.zeros((H, W, 3), np.uint8)
    img[...] = (10, 40, 20)
    x0, y0, x1, y1 = box
    img[y0:y1, x0:x1] = (255, 200, 255)
    want = np.zeros((H, W), bool)
    want[y0:y1, x0:x1] = True
    return img, want


def test_crop_auto_segments_a_small_wound_again_and_pastes_it_back(tmp_path):
    seg = Segmenter(mean_probability_model(tmp_path))
    img, want = small_wound_frame()
    one = seg.segment(img, crop="none")
    assert one.passes == 1 and one.crop is None
    assert not np.array_equal(one.mask, want)  # 16× downscaled: the first pass cannot be exact
    two = seg.segment(img, crop="auto")
    assert two.passes == 2
    x0, y0, x1, y1 = two.crop
    assert (x1 - x0, y1 - y0) == (64, 64)  # the input size: a native-resolution crop
    assert x0 <= 600 and y0 <= 300 and x1 >= 620 and y1 >= 322
    np.testing.assert_array_equal(two.mask, want)  # native resolution inside the crop: exact
    # the probability map is pasted back too
    p = np.array([255, 200, 255]).mean() / 255
    assert two.probability[310, 610] == pytest.approx(p, abs=1e-6)
    assert len(two.components) == 1 and two.components[0].area_px == 20 * 22


def test_crop_auto_gives_far_apart_wounds_a_crop_each(tmp_path):
    seg = Segmenter(mean_probability_model(tmp_path))
    img, want = small_wound_frame()
    img[60:80, 40:62] = (255, 200, 255)  # a second small wound, far from the first
    want[60:80, 40:62] = True
    r = seg.segment(img)
    assert r.passes == 3 and len(r.crops) == 2
    assert all((x1 - x0, y1 - y0) == (64, 64) for x0, y0, x1, y1 in r.crops)
    np.testing.assert_array_equal(r.mask, want)
    assert sorted(c.area_px for c in r.components) == [20 * 22, 20 * 22]


def test_detect_threshold_gives_a_faint_small_wound_its_close_look(tmp_path):
    img, want = small_wound_frame(box=(600, 300, 610, 310))  # 10 px: blurred to p < 0.5 at 1/16 scale
    plain = Segmenter(mean_probability_model(tmp_path))
    first = plain.segment(img, crop="none")
    assert not first.mask.any() and 0.25 < first.probability.max() < 0.5  # the setup: a miss at 0.5
    assert not plain.segment(img).mask.any()  # without a detect threshold, no second pass: still missed
    seg = Segmenter(mean_probability_model(tmp_path), detect_threshold=0.25)
    assert seg.segment(img, crop="none").passes == 1 and not seg.segment(img, crop="none").mask.any()
    r = seg.segment(img)
    assert r.passes == 2
    np.testing.assert_array_equal(r.mask, want)  # decided at 0.5, at native resolution


def test_detect_threshold_candidate_rejected_by_the_fine_pass(tmp_path):
    img, _ = small_wound_frame(box=(600, 300, 640, 340))
    img[300:340, 600:640] = (100, 100, 110)  # p = 0.41 everywhere in the patch: a candidate at 0.25 ...
    seg = Segmenter(mean_probability_model(tmp_path, detect_threshold=0.25))  # from the description
    assert seg.detect_threshold == 0.25
    r = seg.segment(img)
    assert r.passes == 2 and not r.mask.any()  # ... that the fine pass at 0.5 rejects


def test_crop_auto_keeps_one_pass_for_a_wound_that_fills_the_frame(tmp_path):
    seg = Segmenter(mean_probability_model(tmp_path))
    img, want = small_wound_frame(256, 256, (40, 50, 220, 230))
    r = seg.segment(img)
    assert r.passes == 1 and r.crop is None
    assert (r.mask ^ want).sum() < 0.02 * want.sum()


def test_crop_at_a_point_keeps_the_wound_there(tmp_path):
    seg = Segmenter(mean_probability_model(tmp_path))
    img, want = small_wound_frame()
    img[100:130, 100:130] = (255, 200, 255)  # a second wound elsewhere, not the tapped one
    r = seg.segment(img, crop=(610, 310))
    np.testing.assert_array_equal(r.mask, want)
    x0, y0, x1, y1 = r.crop
    assert x0 <= 610 < x1 and y0 <= 310 < y1
    with pytest.raises(SegmentationError, match="outside"):
        seg.segment(img, crop=(5000, 10))


def test_parse_crop():
    assert parse_crop("auto") == "auto" and parse_crop("NONE") == "none"
    assert parse_crop("12,34.5") == (12.0, 34.5)
    for bad in ("1", "a,b", "1,2,3", "nan,1"):
        with pytest.raises(SegmentationError, match="crop"):
            parse_crop(bad)


# ----------------------------------------------------------------------------- mask cleaning


def test_clean_mask_fills_holes_drops_specks_and_small_satellites():
    m = np.zeros((200, 200), bool)
    m[20:80, 20:80] = True  # largest: 3600 px
    m[40:50, 40:50] = False  # a hole: filled
    m[120:150, 120:150] = True  # 900 px >= 10 % of 3600: a second wound, kept
    m[20:35, 150:165] = True  # 225 px < 10 %: dropped
    m[190, 190] = True  # a speck: dropped
    out, comps = clean_mask(m)
    want = np.zeros_like(m)
    want[20:80, 20:80] = True
    want[120:150, 120:150] = True
    np.testing.assert_array_equal(out, want)
    assert [c.area_px for c in comps] == [3600, 900]
    assert comps[0].bbox == (20, 20, 80, 80) and comps[0].centroid == pytest.approx((49.5, 49.5))
    out2, _ = clean_mask(m, CleanRule(keep_fraction=0.0))
    assert out2[20:35, 150:165].all() and not out2[190, 190]


def test_fill_holes_matches_scipy():
    from scipy import ndimage

    rng = np.random.default_rng(3)
    for _ in range(5):
        m = rng.random((60, 80)) < 0.45
        np.testing.assert_array_equal(fill_holes_fn(m), ndimage.binary_fill_holes(m))


def test_clean_mask_empty():
    out, comps = clean_mask(np.zeros((50, 60), bool))
    assert out.shape == (50, 60) and not out.any() and comps == []


# ----------------------------------------------------------------------------- bad inputs


def test_missing_and_unreadable_model(tmp_path):
    with pytest.raises(SegmentationError, match="not found"):
        Segmenter(tmp_path / "nope.onnx")
    bad = tmp_path / "garbage.onnx"
    bad.write_bytes(b"this is not a protobuf" * 10)
    bad.with_name(bad.name + ".json").write_text(json.dumps({"input_size": [64, 64]}))
    with pytest.raises(SegmentationError, match="garbage.onnx: not a readable ONNX model"):
        Segmenter(bad)


def test_model_with_wrong_input(tmp_path):
    one_channel = _save(
        tmp_path / "c1.onnx",
        [helper.make_node("Identity", ["image"], ["out"])],
        ("N", 1, "H", "W"),
        in_shape=("N", 1, "H", "W"),
        spec={"input_size": [64, 64], "output": "probability"},
    )
    with pytest.raises(SegmentationError, match="1 channels; expected 3"):
        Segmenter(one_channel)
    fixed = _save(
        tmp_path / "fixed.onnx",
        [helper.make_node("Identity", ["image"], ["out"])],
        (1, 3, 32, 32),
        in_shape=(1, 3, 32, 32),
        spec={"input_size": [64, 64], "wound_class": 0},
    )
    with pytest.raises(SegmentationError, match="fixed at 32"):
        Segmenter(fixed)
    rank3 = _save(
        tmp_path / "r3.onnx",
        [helper.make_node("Identity", ["image"], ["out"])],
        ("C", "H", "W"),
        in_shape=("C", "H", "W"),
        spec={"input_size": [64, 64]},
    )
    with pytest.raises(SegmentationError, match="expected N x 3 x H x W"):
        Segmenter(rank3)


def test_model_with_wrong_output(tmp_path):
    with pytest.raises(SegmentationError, match="3 classes but wound_class is 5"):
        Segmenter(pooled_logits_model(tmp_path, wound_class=5))
    flat = _save(
        tmp_path / "flat.onnx",
        [helper.make_node("Flatten", ["image"], ["out"], axis=1)],
        ("N", "F"),
        spec={"input_size": [64, 64], "output": "probability"},
    )
    with pytest.raises(SegmentationError, match="does not fit output 'probability'"):
        Segmenter(flat)
    with pytest.raises(SegmentationError, match="'mask' output must be"):
        Segmenter(identity_model(tmp_path, output="mask"))


def test_bad_model_description(tmp_path):
    p = mean_probability_model(tmp_path)
    js = Path(str(p) + ".json")
    for d, msg in (
        ({"output": "probability"}, "missing 'input_size'"),
        ({"input_size": [64, 64], "channel_order": "RGBA"}, "channel_order"),
        ({"input_size": [64, 64], "output": "scores"}, "'output' must be"),
        ({"input_size": [64, 64], "std": [1, 0, 1]}, "'std' must be positive"),
        ({"input_size": "big"}, "input_size"),
        ({"input_size": [64, 64], "detect_threshold": "low"}, "'detect_threshold' must be a number"),
        ({"input_size": [64, 64], "detect_threshold": 0}, "'detect_threshold' must be in"),
    ):
        js.write_text(json.dumps(d))
        with pytest.raises(SegmentationError, match=msg) as info:
            Segmenter(p)
        assert "meanprob.onnx.json" in str(info.value)
    js.write_text("{not json")
    with pytest.raises(SegmentationError, match="not valid JSON"):
        Segmenter(p)


def test_description_from_onnx_metadata(tmp_path):
    node = helper.make_node("ReduceMean", ["image"], ["out"], axes=[1], keepdims=1)
    meta = {
        "input_size": "[48, 40]",
        "output": "probability",
        "threshold": "0.25",
        "mean": "[0, 0, 0]",
        "std": "[1, 1, 1]",
        "channel_order": "RGB",
        "licence": "test only",
        "name": "meta-model",
    }
    p = _save(tmp_path / "meta.onnx", [node], ("N", 1, "H", "W"), metadata=meta)
    seg = Segmenter(p)
    assert seg.spec.input_size == (48, 40) and seg.spec.threshold == 0.25 and seg.spec.name == "meta-model"
    assert seg.spec.licence == "test only"
    bare = _save(tmp_path / "bare.onnx", [node], ("N", 1, "H", "W"))
    with pytest.raises(SegmentationError, match="no model description"):
        Segmenter(bare)


def test_bad_images(tmp_path):
    seg = Segmenter(mean_probability_model(tmp_path))
    with pytest.raises(SegmentationError, match="grey"):
        seg.segment(np.zeros((64, 64), np.uint8), name="g.png")
    with pytest.raises(SegmentationError, match="R = G = B"):
        seg.segment(np.full((64, 64, 3), 128, np.uint8))
    with pytest.raises(SegmentationError, match="too small"):
        seg.segment(colour_noise(10, 10))
    with pytest.raises(SegmentationError, match="uint8"):
        seg.segment(colour_noise(64, 64).astype(np.float32))
    with pytest.raises(SegmentationError, match="H x W x 3"):
        seg.segment(np.zeros((64, 64, 4), np.uint8))
    corrupt = tmp_path / "broken.jpg"
    corrupt.write_bytes(b"\xff\xd8\xff\xe0 truncated")
    with pytest.raises(SegmentationError, match="broken.jpg: not a readable image"):
        read_rgb_image(corrupt)
    import cv2

    cv2.imwrite(str(tmp_path / "grey.png"), np.zeros((64, 64), np.uint8))
    with pytest.raises(SegmentationError, match="grey.png: a grey"):
        read_rgb_image(tmp_path / "grey.png")
    cv2.imwrite(str(tmp_path / "c.png"), colour_noise(40, 50))
    assert read_rgb_image(tmp_path / "c.png").shape == (40, 50, 3)


# ----------------------------------------------------------------------------- captures and CLI


def _capture(n=2, with_masks=False):
    from woundview.types import CameraIntrinsics, Capture, RGBDFrame

    img, want = small_wound_frame(240, 320, (100, 80, 120, 104))
    frames = [RGBDFrame(img.copy(), np.zeros((240, 320), np.float32), i) for i in range(n)]
    masks = {0: want.copy()} if with_masks else {}
    return Capture(frames, CameraIntrinsics(320, 240, 300.0, 300.0, 159.5, 119.5), masks=masks), want


def test_segment_capture(tmp_path):
    cap, want = _capture(3)
    seg = Segmenter(mean_probability_model(tmp_path))
    calls = []
    masks = segment_capture(cap, [0, 2], segmenter=seg, progress=lambda m, f: calls.append(f))
    assert sorted(masks) == [0, 2]
    for m in masks.values():
        np.testing.assert_array_equal(m, want)
    assert calls[-1] == 1.0


def test_supplied_masks_bypass_the_model():
    cap, want = _capture(2, with_masks=True)

    class NoModel:
        def segment(self, *a, **k):
            raise AssertionError("the model must not run when masks are supplied")

    masks, origin = capture_masks(cap, segmenter=NoModel())
    assert origin == "supplied" and list(masks) == [0]
    np.testing.assert_array_equal(masks[0], want)


def test_cli_writes_one_mask_per_image(tmp_path):
    import cv2
    from click.testing import CliRunner

    from woundview.cli import main

    model = mean_probability_model(tmp_path)
    src = tmp_path / "imgs"
    src.mkdir()
    img, want = small_wound_frame(240, 320, (100, 80, 120, 104))
    cv2.imwrite(str(src / "a.png"), img[..., ::-1])
    cv2.imwrite(str(src / "b.png"), np.ascontiguousarray(img[:, ::-1, ::-1]))
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["segment", str(src), "--out", str(out), "--model", str(model)])
    assert r.exit_code == 0, r.output
    a = cv2.imread(str(out / "a.png"), cv2.IMREAD_UNCHANGED)
    b = cv2.imread(str(out / "b.png"), cv2.IMREAD_UNCHANGED)
    assert a.dtype == np.uint8 and a.shape == (240, 320) and set(np.unique(a)) == {0, 255}
    np.testing.assert_array_equal(a > 0, want)
    np.testing.assert_array_equal(b > 0, want[:, ::-1])
    assert "2 image(s), wound found in 2" in r.output
    r = CliRunner().invoke(
        main, ["segment", str(src / "a.png"), "--out", str(out), "--model", str(model), "--crop", "1,2,3"]
    )
    assert r.exit_code == 1 and "crop" in r.output
    r = CliRunner().invoke(main, ["segment", str(src / "a.png"), "--out", str(out), "--frames", "1"])
    assert r.exit_code == 2


# ----------------------------------------------------------------------------- the shipped model

#: well below the Dice reported in the model's JSON / README (see scripts/eval_segmenter.py): model 1.1
#: scored 0.836 on these 20 images at its former threshold 0.8 (0.821 on all 100; 0.813 at 0.6); the floor
#: catches a broken export or pre-processing
SHIPPED_DICE_FLOOR = 0.7


def test_shipped_model_description():
    p = default_model_path()
    spec = ModelSpec.load(p)
    assert "non-commercial" in spec.licence.lower() or "nc" in spec.licence.lower()
    assert "FUSeg" in json.dumps(spec.training_data)


def test_shipped_model_on_held_out_fuseg(fuseg_train):
    import cv2

    ids = (ROOT / "scripts" / "segmenter_val_split.txt").read_text().split()
    seg = Segmenter()
    dices = []
    for i in ids[:20]:
        rgb = read_rgb_image(fuseg_train / "images" / f"{i}.jpg")
        gt = cv2.imread(str(fuseg_train / "labels" / f"{i}.png"), cv2.IMREAD_GRAYSCALE) > 127
        m = seg.segment(rgb).mask
        tot = m.sum() + gt.sum()
        dices.append(1.0 if tot == 0 else 2 * (m & gt).sum() / tot)
    assert np.mean(dices) >= SHIPPED_DICE_FLOOR, dices


#: the shipped model scored Dice 0.96 (crop auto) on pis4 frames against their ground truth
PHANTOM_DICE_FLOOR = 0.8


@pytest.mark.slow
def test_shipped_model_on_phantom_frames(phantom_factory):
    from woundview.io import read_mask
    from woundview.sources import read_capture

    folder = phantom_factory("pis4", frames=2, seed=0)
    cap = read_capture(folder)
    seg = Segmenter()
    for f in cap.frames:
        gt = read_mask(Path(folder) / "gt" / "masks" / f"{f.name}.png", f.shape)
        m = seg.segment(f.color).mask
        dice = 2 * (m & gt).sum() / (m.sum() + gt.sum())
        assert dice >= PHANTOM_DICE_FLOOR, (f.name, dice)


def test_evidence_rule_comes_from_the_description(tmp_path):
    """The evidence cuts depend on the model's calibration: the description's ``evidence`` key sets them,
    without it the default rule applies, ``reject=None`` turns it off, and a bad key is named."""
    from woundview.segmentation import DEFAULT_REJECT, RejectRule

    p = mean_probability_model(tmp_path, "ev.onnx", evidence={"min_both_probability": 0.3})
    assert Segmenter(p).reject == RejectRule(0.3, DEFAULT_REJECT.min_contrast)
    assert Segmenter(p, reject=None).reject is None
    assert Segmenter(mean_probability_model(tmp_path, "plain.onnx")).reject == DEFAULT_REJECT
    for bad in ({"min_both_probability": 1.5}, {"min_contrast": "high"}, {"min_prob": 0.5}, [0.85]):
        with pytest.raises(SegmentationError, match="evidence"):
            Segmenter(mean_probability_model(tmp_path, "bad.onnx", evidence=bad))


def test_aruco_markers_are_never_wound(tmp_path):
    """A stand-in model that calls every dark pixel a wound marks an ArUco marker's black pattern; the
    segmenter keeps the marker (and its white margin) out of the mask by default, keeps a dark wound beside it,
    counts the marker, and ``markers=None`` turns that off."""
    import cv2

    one = helper.make_tensor("one", TensorProto.FLOAT, [], [1.0])
    nodes = [
        helper.make_node("ReduceMean", ["image"], ["m"], axes=[1], keepdims=1),
        helper.make_node("Sub", ["one", "m"], ["out"]),
    ]
    model = _save(
        tmp_path / "dark.onnx",
        nodes,
        ("N", 1, "H", "W"),
        initializers=[one],
        spec={"input_size": [240, 320], "output": "probability", "threshold": 0.5, **PLAIN},
    )
    rgb = np.full((480, 640, 3), (205, 160, 130), np.uint8)  # skin
    marker = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), 3, 96)
    rgb[100:196, 100:196] = marker[..., None]  # on a white margin of skin-free paper
    rgb[76:100, 76:220] = rgb[196:220, 76:220] = rgb[76:220, 76:100] = rgb[76:220, 196:220] = 255
    cv2.circle(rgb, (430, 300), 40, (60, 20, 20), -1)  # a dark wound
    wound = np.zeros(rgb.shape[:2], np.uint8)
    cv2.circle(wound, (430, 300), 40, 1, -1)
    plain = Segmenter(model, markers=None, reject=None).segment(rgb, crop="none")
    assert plain.mask[100:196, 100:196].mean() > 0.3 and plain.markers == 0  # the model is fooled by the marker
    r = Segmenter(model, reject=None).segment(rgb, crop="none")
    assert r.markers == 1
    assert not r.mask[76:220, 76:220].any() and float(r.probability[100:196, 100:196].max()) == 0.0
    inter = (r.mask & (wound > 0)).sum()
    assert 2 * inter / (r.mask.sum() + wound.sum()) > 0.95  # the wound is kept whole
    from woundview.errors import InputError

    with pytest.raises(InputError, match="'DICT_NOPE': not an OpenCV ArUco dictionary"):
        Segmenter(model, markers="DICT_NOPE").segment(rgb, crop="none")
