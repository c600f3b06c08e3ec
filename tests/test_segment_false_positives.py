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
    grain = cv2.resize(rng.integers(0, 256, (H // 16, W // 16, 3)).astype(np.uint8), (W, H),
                       interpolation=cv2.INTER_CUBIC)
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
    crops = [(y, x) for y in range(0, H - 192 + 1, 16) for x in range(0, W - 256 + 1, 16)
             if not bad[y:y + 192, x:x + 256].any()]
    assert crops, "no wound-free 256x192 crop in the frame"
    y, x = crops[len(crops) // 2]
    r = seg.segment(np.ascontiguousarray(f.color[y:y + 192, x:x + 256]))
    assert r.area_px / r.mask.size <= FP_FRACTION
    whole = seg.segment(f.color).mask
    assert 2 * (whole & gt).sum() / (whole.sum() + gt.sum()) > 0.8


def test_evidence_test_drops_a_confident_looking_noise_region(seg):
    """Uniform colour noise on which the bare model marks a "wound" of several % of the frame (the mirrored
    pass disagrees on it); the default evidence test drops it, and says why."""
    rng = np.random.default_rng(9)
    rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    rgb = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)  # the second draw: 6.8 % of the frame bare
    bare = Segmenter(reject=None).segment(rgb)
    if bare.area_px / bare.mask.size <= FP_FRACTION:  # another model may not be fooled by this image
        pytest.skip("the bare model finds no false wound on this image (model 1.1 marks 6.8 % of it)")
    r = seg.segment(rgb)
    assert r.area_px / r.mask.size <= FP_FRACTION
    assert r.rejected and all(e["both_probability"] < 0.85 or e["contrast"] < 4.0 for e in r.rejected)


def test_region_evidence_of_a_painted_disc():
    """A flat red disc on flat skin with a known probability map: the ring/inside colours give the analytic
    ΔE, the core probability is that of both passes (p − |Δp|/2), and the rule keeps or drops it."""
    import cv2

    from woundview.segmentation import RejectRule, _components, region_evidence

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
    import cv2
    import json

    from click.testing import CliRunner

    from woundview.cli import main

    rng = np.random.default_rng(9)
    rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    rgb = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    img = tmp_path / "noise.png"
    cv2.imwrite(str(img), rgb[..., ::-1])
    out = {}
    for flag in ([], ["--keep-unsure"]):
        r = CliRunner().invoke(main, ["segment", str(img), "--out", str(tmp_path / f"out{len(flag)}"), "--json", *flag])
        assert r.exit_code == 0, r.output
        out[bool(flag)] = json.loads(r.output)["images"][0]
    if out[True]["wound_fraction"] <= FP_FRACTION:
        pytest.skip("the bare model finds no false wound on this image (model 1.1 marks 6.8 % of it)")
    assert out[False]["wound_fraction"] <= FP_FRACTION and out[False]["rejected_regions"] >= 1
    assert out[True]["rejected_regions"] == 0
    assert out[False]["regions"] == []  # nothing kept, nothing to describe
