"""The measure pipeline and CLI on a synthetic capture with an analytic reconstruction.

The reconstruction is replaced by a stand-in returning the analytic skin mesh and the exact poses,
so that these tests pin the chaining, the rejections, the files written and the exit codes; the
phantom end to end (real reconstruction) is in test_measure_phantom.py.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np
import pytest
from _plane_scene import DIST, R_WOUND, K, look_at, render_plane_view, skin_mesh
from click.testing import CliRunner

from woundview.errors import ReconstructionError
from woundview.io import write_json, write_poses
from woundview.types import MEASUREMENT_KEYS, Capture, RGBDFrame


@dataclass
class FakeKeyframe:
    index: int
    T_reference_keyframe: np.ndarray
    kept: bool = True
    reason: str | None = None
    fitness: float | None = 1.0
    rmse_m: float | None = 0.0005


@dataclass
class FakeReconstruction:
    mesh: object
    reference_frame: int
    keyframes: list
    timings_s: dict = field(default_factory=lambda: {"total": 0.1})
    fit_residual_m: float | None = 0.0003

    @property
    def kept(self):
        return [k for k in self.keyframes if k.kept]

    def to_json(self):
        return {"schema": "fake", "reference_frame": self.reference_frame}

    def write(self, out):
        self.mesh.save_ply(out / "mesh.ply")
        write_poses(out / "poses.txt", [(k.index, k.T_reference_keyframe) for k in self.kept])
        write_json(out / "reconstruction.json", self.to_json())


def assert_ok_but_flat(quality: dict | object, *, clinical_own: bool = False) -> None:
    """The stand-in's wound is a flat disk on an exact plane (depth 0, fit residual 0.3 mm): its downgrades must
    be the depth's detection limit ("no measurable depth") on the depths, the volume and the box's thickness, and
    at most the perimeter's and the box length's and width's own "its 2σ exceeds the tolerance" on that number
    (its mesh has 1.5 mm edges: each end of a box extent is placed to ±0.43 mm, so the box's 2σ exceeds 1 mm
    whatever its value — session 6's rule) — the other outline numbers stay ``ok``.  ``clinical_own``: the
    clinical length's and width's own 2σ rule may fire too (model masks: the segmentation's edge σ adds to
    their whole 2σ, held to 1.5 mm since session 7)."""
    from woundview.measure import DEPTH_KEYS
    from woundview.types import MEASUREMENT_KEYS

    q = quality if isinstance(quality, dict) else quality.to_dict()
    depth = [r for r in q["reasons"] if r.startswith("no measurable depth")]
    own = {
        k: [r for r in q["reasons"] if r.startswith(f"{k}: its 2σ")]
        for k in ("perimeter_mm", "box_length_mm", "box_width_mm") + (("length_mm", "width_mm") if clinical_own else ())
    }
    assert depth and all(len(v) <= 1 for v in own.values()), q["reasons"]
    assert len(depth) + sum(len(v) for v in own.values()) == len(q["reasons"]), q["reasons"]
    assert q["status"] == "low_confidence"
    assert set(q["by_measure"]) == set(MEASUREMENT_KEYS)
    for k, v in q["by_measure"].items():
        if k in DEPTH_KEYS:
            assert v == {"status": "low_confidence", "reasons": depth}, (k, v)
        elif own.get(k):
            assert v == {"status": "low_confidence", "reasons": own[k]}, (k, v)
        else:
            assert v == {"status": "ok", "reasons": []}, (k, v)


N_FRAMES = 8


def make_capture(mask_fn=None):
    eyes = [
        np.array([0.06 * np.cos(a), 0.06 * np.sin(a), 0.0]) for a in np.linspace(0, 2 * np.pi, N_FRAMES, endpoint=False)
    ]
    poses = [look_at(e, np.array([0.0, 0.0, DIST])) for e in eyes]
    frames, masks = [], {}
    rng = np.random.default_rng(0)
    for i, T in enumerate(poses):
        v = render_plane_view(T, i)
        frames.append(RGBDFrame(rng.integers(0, 255, (K.height, K.width, 3), dtype=np.uint8), v.depth_m, i))
        masks[i] = v.mask if mask_fn is None else mask_fn(i, v.mask)
    return Capture(frames, K, masks=masks), poses


@pytest.fixture
def fake_recon(monkeypatch):
    state = {"fail": None, "drop": set()}

    def run_reconstruction(capture, config, *, masks=None, progress=None):
        if state["fail"]:
            raise ReconstructionError(state["fail"])
        _, poses = make_capture()
        ids = list(config.frame_ids) if config.frame_ids else [0, 2, 4, 6]
        T_ref = np.linalg.inv(poses[ids[0]])
        kfs = [
            FakeKeyframe(
                i,
                T_ref @ poses[i],
                kept=i not in state["drop"],
                reason="odometry diverged" if i in state["drop"] else None,
            )
            for i in ids
        ]
        mesh, _, _ = skin_mesh(spacing=0.0015)
        from woundview.types import Mesh, apply

        return FakeReconstruction(Mesh(apply(T_ref, mesh.vertices_m), mesh.faces), ids[0], kfs)

    import woundview.pipeline.reconstruct as rec

    monkeypatch.setattr(rec, "run_reconstruction", run_reconstruction)
    return state


def test_run_measure_and_write(fake_recon, tmp_path):
    from woundview.pipeline.measure import MeasureConfig, remeasure, run_measure

    cap, _ = make_capture()
    res = run_measure(cap, MeasureConfig())
    m = res.measurements
    assert_ok_but_flat(m.quality)
    assert m.area_mm2 == pytest.approx(np.pi * R_WOUND**2 * 1e6, rel=0.04)
    res.write(tmp_path)
    for name in ("measurements.json", "mesh.ply", "wound_bed.ply", "poses.txt", "reconstruction.json", "boundary.json"):
        assert (tmp_path / name).is_file(), name
    assert sorted(p.name for p in (tmp_path / "masks").iterdir()) == [f"{i:06d}.png" for i in (0, 2, 4, 6)]
    d = json.loads((tmp_path / "measurements.json").read_text())
    assert d["schema"] == "woundview/measurements/1"
    for k in MEASUREMENT_KEYS:
        assert isinstance(d[k], float) and isinstance(d["uncertainty"][k], float), k
    for k in (
        "area_sdc_mm2",
        "other_beds",
        "head_direction",
        "reference_frame",
        "keyframes",
        "quality",
        "timings_s",
        "versions",
    ):
        assert k in d, k
    assert d["reference_frame"] == 0 and d["keyframes"]["kept"] == [0, 2, 4, 6]
    assert d["head_direction"]["spec"] == "image-up"
    b = json.loads((tmp_path / "boundary.json").read_text())
    pts = np.array(b["points"])
    # the boundary lies on the wound's edge (reference frame of keyframe 0)
    assert pts.shape[1] == 3 and len(pts) > 50
    # corrections: another head direction reuses the transfer and swaps length and width on an ellipse-free disk
    r2 = remeasure(res, head_direction="image-right")
    assert r2.measurements.length_mm == pytest.approx(m.width_mm, abs=1.0)
    assert r2.measurements.extra["head_direction"]["spec"] == "image-right"
    # edited masks: erase the wound in every keyframe → rejected
    r3 = remeasure(res, masks={i: np.zeros_like(v) for i, v in res.masks.items()})
    assert r3.rejected and "no wound in any mask" in r3.measurements.quality.reasons[0]


def test_dropped_keyframe_lowers_confidence(fake_recon):
    from woundview.pipeline.measure import run_measure

    fake_recon["drop"] = {4}
    res = run_measure(make_capture()[0])
    assert res.status == "low_confidence"
    assert any("dropped" in r for r in res.measurements.quality.reasons)
    assert res.to_json()["keyframes"]["dropped"] == [{"index": 4, "reason": "odometry diverged"}]


@pytest.mark.parametrize(
    "case, reason",
    [
        ("empty", "no wound in any mask"),
        ("border", "cut by the image border in every keyframe"),
        ("registration", "reconstruction rejected"),
    ],
)
def test_rejections(fake_recon, tmp_path, case, reason):
    from woundview.pipeline.measure import run_measure

    if case == "empty":
        cap, _ = make_capture(lambda i, m: np.zeros_like(m))
    elif case == "border":

        def cut(i, m):
            m = m.copy()
            m[:, :3] = True
            return m

        cap, _ = make_capture(cut)
    else:
        cap, _ = make_capture()
        fake_recon["fail"] = "only 1 of 4 keyframes could be registered"
    res = run_measure(cap)
    assert res.rejected
    assert reason in res.measurements.quality.reasons[0]
    res.write(tmp_path)
    d = json.loads((tmp_path / "measurements.json").read_text())
    assert d["quality"]["status"] == "rejected"
    assert all(d[k] is None for k in MEASUREMENT_KEYS) and d["area_sdc_mm2"] is None


def _write_capture(tmp_path, **kw):
    from woundview.sources.folder import write_capture_folder

    cap, _ = make_capture(**kw)
    write_capture_folder(cap, tmp_path / "cap")
    return tmp_path / "cap"


def test_cli_measure(fake_recon, tmp_path):
    from woundview.cli import main

    capdir = _write_capture(tmp_path)
    r = CliRunner().invoke(main, ["measure", str(capdir), "--out", str(tmp_path / "out"), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert_ok_but_flat(d["quality"])
    assert d["area_mm2"] > 600 and d["depth_detection"]["detected"] is False
    assert (tmp_path / "out" / "wound_bed.ply").is_file()
    # the text summary marks the numbers that are not ok, beside them
    r = CliRunner().invoke(main, ["measure", str(capdir), "--out", str(tmp_path / "out2")])
    assert r.exit_code == 0, r.output
    lines = {ln.split(":", 1)[0].strip(): ln for ln in r.stdout.splitlines()}
    assert "[" not in lines["area"]
    # the perimeter is ok, or low confidence by its own 2σ rule only (assert_ok_but_flat above)
    assert "[" not in lines["perimeter"] or lines["perimeter"].endswith("[low confidence: perimeter_mm]")
    assert lines["L × W × D"].endswith("[low confidence: max_depth_mm]")
    assert lines["volume"].endswith("[low confidence: volume_mm3]")
    # the box's depth (no measurable depth), and its length and width when their own 2σ rule lowers them
    box_own = [k for k in ("box_length_mm", "box_width_mm") if d["quality"]["by_measure"][k]["status"] != "ok"]
    assert lines["box"].endswith("[low confidence: " + ", ".join(box_own + ["box_depth_mm"]) + "]"), lines["box"]


def test_cli_measure_rejected_exit_1(fake_recon, tmp_path):
    from woundview.cli import main

    capdir = _write_capture(tmp_path, mask_fn=lambda i, m: np.zeros_like(m))
    r = CliRunner().invoke(main, ["measure", str(capdir), "--out", str(tmp_path / "out")])
    assert r.exit_code == 1
    assert "rejected: no wound in any mask" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    d = json.loads((tmp_path / "out" / "measurements.json").read_text())
    assert d["quality"]["status"] == "rejected"


def test_cli_usage_errors(fake_recon, tmp_path):
    from woundview.cli import main

    capdir = _write_capture(tmp_path)
    r = CliRunner().invoke(main, ["measure", str(capdir), "--out", str(tmp_path / "o"), "--head-direction", "up"])
    assert r.exit_code == 2 and "head direction" in r.output
    r = CliRunner().invoke(main, ["measure", str(capdir), "--out", str(tmp_path / "o"), "--frame-ids", "a,b"])
    assert r.exit_code == 2


def test_cli_repeatability(fake_recon, tmp_path):
    from woundview.cli import main
    from woundview.cli.measure import repeat_frame_ids

    assert repeat_frame_ids(8, 4, 2) == [(0, 2, 4, 6), (1, 3, 5, 7)]
    assert repeat_frame_ids(40, 4, 5) == [
        (0, 12, 23, 35),
        (1, 13, 24, 36),
        (2, 14, 25, 37),
        (3, 15, 26, 38),
        (4, 16, 27, 39),
    ]
    capdir = _write_capture(tmp_path)
    r = CliRunner().invoke(main, ["repeatability", str(capdir), "--runs", "2", "--out", str(tmp_path / "rep")])
    assert r.exit_code == 0, r.output
    d = json.loads((tmp_path / "rep" / "repeatability.json").read_text())
    assert [run["frame_ids"] for run in d["runs"]] == [[0, 2, 4, 6], [1, 3, 5, 7]]
    s = d["summary"]["area_mm2"]
    a = [run["area_mm2"] for run in d["runs"]]
    assert s["mean"] == pytest.approx(np.mean(a)) and s["max_pairwise"] == pytest.approx(abs(a[0] - a[1]))
    assert "repositioning" in CliRunner().invoke(main, ["repeatability", "--help"]).output


class FakeSegmenter:
    """Stands in for the model: each frame's true mask grown by ``grow_px``, its wound probability a
    logistic ramp across the edge of scale ``soft_px`` (sharp: the model is sure of the edge)."""

    def __init__(self, capture, true_masks, *, soft_px=0.3, grow_px=0.0, with_probability=True):
        self.capture, self.true = capture, true_masks
        self.soft, self.grow, self.with_p = soft_px, grow_px, with_probability

    def segment(self, rgb, *, crop="auto", name=""):
        from types import SimpleNamespace

        import cv2

        i = next(f.index for f in self.capture.frames if f.color is rgb)
        m = self.true[i].astype(np.uint8)
        inside = cv2.distanceTransform(m, cv2.DIST_L2, 5)
        outside = cv2.distanceTransform(1 - m, cv2.DIST_L2, 5)
        sd = np.where(m > 0, inside - 0.5, 0.5 - outside) + self.grow  # signed distance to the edge, px
        p = (1 / (1 + np.exp(np.clip(-sd / self.soft, -50, 50)))).astype(np.float32)
        return SimpleNamespace(mask=p > 0.5, probability=p if self.with_p else None)


def _model_capture():
    cap, _ = make_capture()
    true = dict(cap.masks)
    cap.masks = {}
    return cap, true


def test_model_masks_sure_of_the_edge_pass_the_unsure_edge_rule(fake_recon):
    """Masks sure of their edge: no "unsure edge" downgrade.  The area is judged with its edge term (issue 12,
    session 10): with model 1.1's scale for every number (a model without ``edge_sigma_scale``) the pixel grid
    alone moves this 15-px-radius disk's area past 2 %, so the area is held by that rule and no other; with a
    model calibrated to an area scale of 0.3 it is ok.  The clinical length and width only by their own whole
    2σ (the segmentation's edge σ in it, session 7)."""
    from types import SimpleNamespace

    from woundview.measure import number_tolerance
    from woundview.pipeline.measure import MeasureConfig, run_measure
    from woundview.seg_uncertainty import EDGE_RAMP_SCALE, edge_scales

    cap, true = _model_capture()
    res = run_measure(cap, segmenter=FakeSegmenter(cap, true, soft_px=0.3))
    m = res.measurements
    assert res.mask_source == "model"
    assert not any(r.startswith("the segmentation model is unsure") for r in m.quality.reasons)
    terms = m.extra["uncertainty_terms"]
    tol = number_tolerance("area_mm2", {"area_mm2": m.area_mm2, "perimeter_mm": m.perimeter_mm})
    assert (
        2 * terms["model"]["area_mm2"]
        <= tol
        < 2 * np.hypot(terms["model"]["area_mm2"], terms["segmentation"]["area_mm2"])
    )
    q = m.quality.by_measure["area_mm2"]
    assert q.status == "low_confidence" and len(q.reasons) == 1
    assert q.reasons[0].startswith("area_mm2: the segmentation mask's edge could move it")
    bands = [c["edge_band"] for c in m.extra["segmentation"].values()]
    assert len(bands) == 4 and max(bands) < MeasureConfig().edge_band_limit
    assert m.area_mm2 == pytest.approx(np.pi * R_WOUND**2 * 1e6, rel=0.04)

    calibrated = FakeSegmenter(cap, true, soft_px=0.3)
    calibrated.spec = SimpleNamespace(
        threshold=0.5,
        output="probability",
        name="fake",
        version="1",
        extra={"edge_sigma_scale": {"area_mm2": 0.3, "volume_mm3": 0.3}},
    )
    m2 = run_measure(cap, segmenter=calibrated).measurements
    assert m2.area_mm2 == m.area_mm2
    t2 = m2.extra["uncertainty_terms"]["segmentation"]
    assert t2["area_mm2"] == pytest.approx(terms["segmentation"]["area_mm2"] * 0.3 / EDGE_RAMP_SCALE, rel=1e-4)
    assert t2["length_mm"] == pytest.approx(terms["segmentation"]["length_mm"], rel=1e-6)  # left at the default
    assert next(iter(m2.extra["segmentation"].values()))["edge"]["scale"] == edge_scales(
        calibrated.spec.extra["edge_sigma_scale"]
    )
    assert_ok_but_flat(m2.quality, clinical_own=True)
    assert m2.quality.by_measure["area_mm2"].status == "ok"


@pytest.mark.parametrize("grow_px", [0.0, 2.0], ids=["soft-edge", "soft-and-grown"])
def test_model_unsure_of_the_edge_lowers_confidence(fake_recon, grow_px):
    """Masks that agree between keyframes (the same error in every one) but whose edge the model is
    unsure of: the transfer's agreement check passes them, the model's probabilities do not."""
    from woundview.pipeline.measure import run_measure

    cap, true = _model_capture()
    res = run_measure(cap, segmenter=FakeSegmenter(cap, true, soft_px=3.0, grow_px=grow_px))
    m = res.measurements
    assert m.quality.status == "low_confidence"
    assert any("unsure of the wound's edge" in r for r in m.quality.reasons), m.quality.reasons
    assert m.extra["transfer"]["keyframes"][0]["agreement_iou"] > 0.8  # the masks agree: not what caught it
    assert m.area_mm2 is not None  # a poor but valid result keeps its numbers


def test_model_without_probabilities_has_no_edge_check(fake_recon):
    from woundview.pipeline.measure import run_measure

    cap, true = _model_capture()
    res = run_measure(cap, segmenter=FakeSegmenter(cap, true, soft_px=3.0, with_probability=False))
    assert_ok_but_flat(res.measurements.quality)
    assert all(c["edge_band"] is None for c in res.measurements.extra["segmentation"].values())


def test_segmentation_confidence_band():
    from woundview.pipeline.measure import segmentation_confidence

    yy, xx = np.mgrid[:200, :200]
    r = np.hypot(xx - 100, yy - 100)
    for soft in (0.3, 1.0, 3.0):
        p = 1 / (1 + np.exp(np.clip(-(40 - r) / soft, -50, 50)))
        c = segmentation_confidence(p > 0.5, p)
        # the band |r − 40| < soft · ln 3 (0.25 < p < 0.75) over the disk's area: 4 ln 3 · soft / 40
        assert c["edge_band"] == pytest.approx(4 * np.log(3) * soft / 40, abs=0.02), (soft, c)
    assert segmentation_confidence(np.zeros((5, 5), bool), np.zeros((5, 5)))["edge_band"] is None
    # a model cut at 0.8: the band reaches the cut, |r − 40| within soft · (ln 3, ln 4), over the (smaller) mask
    soft = 2.0
    p = 1 / (1 + np.exp(np.clip(-(40 - r) / soft, -50, 50)))
    c = segmentation_confidence(p > 0.8, p, threshold=0.8)
    r_mask = 40 - soft * np.log(4)
    want = 2 * 40 * soft * (np.log(3) + np.log(4)) / r_mask**2
    assert c["edge_band"] == pytest.approx(want, abs=0.02), (c, want)
    without = segmentation_confidence(p > 0.8, p)["edge_band"]  # 0.25–0.75: misses the ring 0.75–0.8
    assert without == pytest.approx(2 * 40 * soft * 2 * np.log(3) / r_mask**2, abs=0.02)
    assert c["edge_band"] > without


def test_partial_results_come_in_order_with_the_final_numbers(monkeypatch):
    """``run_measure(partial=…)``: masks once the keyframes are chosen, the surface before measurement, then
    the outline with every number equal to the final result's — before the jackknife has run."""
    import woundview.measure.wound as wound
    from woundview.pipeline.measure import run_measure

    jack = []
    real_subset = wound.subset_geometry
    monkeypatch.setattr(wound, "subset_geometry", lambda *a, **k: jack.append(1) or real_subset(*a, **k))
    events = []

    def partial(kind, payload):
        events.append((kind, payload, len(jack)))

    def run_reconstruction(capture, config, *, masks=None, progress=None, on_keyframes=None):
        _, poses = make_capture()
        ids = [0, 2, 4, 6]
        on_keyframes(ids)
        T_ref = np.linalg.inv(poses[0])
        from woundview.types import Mesh, apply

        mesh, _, _ = skin_mesh(spacing=0.0015)
        return FakeReconstruction(
            Mesh(apply(T_ref, mesh.vertices_m), mesh.faces), 0, [FakeKeyframe(i, T_ref @ poses[i]) for i in ids]
        )

    import woundview.pipeline.reconstruct as rec

    monkeypatch.setattr(rec, "run_reconstruction", run_reconstruction)
    cap, true = _model_capture()
    res = run_measure(cap, segmenter=FakeSegmenter(cap, true), partial=partial)
    assert [e[0] for e in events] == ["masks", "surface", "outline"]
    masks = events[0][1]["masks"]
    assert list(masks) == [0, 2, 4, 6] and events[0][1]["reference_frame"] == 0
    for i, m in masks.items():  # the model's masks of the chosen keyframes, the ones measured
        np.testing.assert_array_equal(m, true[i])
    assert events[1][1]["mesh"] is res.reconstruction.mesh
    outline = events[2][1]
    assert outline["values"] == {k: getattr(res.measurements, k) for k in MEASUREMENT_KEYS}
    assert outline["values"]["area_mm2"] == pytest.approx(np.pi * R_WOUND**2 * 1e6, rel=0.04)
    assert outline["boundary_m"].shape[1] == 3 and len(outline["boundary_m"]) > 20
    assert events[2][2] == 0 < len(jack)  # the outline came before any leave-one-out re-measure
