"""The phantom family: drawn parameters stay in the published ranges, a seed is a member, a member's
ground truth matches an independent integration of its bed, and the undermined member folds."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from woundview.phantom import PRESETS, read_ground_truth
from woundview.phantom.family import RANGES, SWEEPS, draw_member, render_member, spec_of
from woundview.phantom.groundtruth import phantom_measurements

SEEDS = range(100)


@pytest.fixture(scope="module")
def members():
    return [draw_member(s) for s in SEEDS]


def _within(x, key, slack=1e-9):
    lo, hi = RANGES[key]
    return lo - slack <= x <= hi + slack


def test_drawn_parameters_stay_in_their_ranges(members):
    for m in members:
        p = m.params
        assert _within(p["long_axis_mm"], "long_axis_mm") and _within(p["aspect"], "aspect")
        assert _within(p["depth_mm"], "depth_mm") and p["depth_mm"] <= 0.4 * p["short_axis_mm"] + 1e-9
        assert _within(p["frames"], "frames") and m.frames == p["frames"]
        assert _within(p["jitter"], "jitter") and _within(p["harmonics_sum"], "harmonics_sum")
        assert p["skin_tone"] in ("light", "medium", "dark") and p["sweep"] in SWEEPS
        if p["wall"] == "rim":
            assert _within(p["wall_p"], "wall_p") and m.spec.main_bed.wall == "rim"
        else:
            assert _within(p["bowl_q"], "bowl_q") and m.spec.main_bed.wall == "power"
        bed = m.spec.main_bed
        # the nominal long axis is the outline's 2a, the short its 2b
        assert max(bed.semi_axes_m) * 2e3 == pytest.approx(p["long_axis_mm"])
        assert bed.semi_axes_m[0] / bed.semi_axes_m[1] == pytest.approx(p["aspect"])
        if m.spec.skin.kind == "cylinder":
            assert _within(m.spec.skin.radius_m * 1e3, "limb_radius_mm")
            u0 = min(b.bounds_uv()[0] for b in m.spec.beds)
            u1 = max(b.bounds_uv()[1] for b in m.spec.beds)
            assert u1 - u0 <= np.pi * m.spec.skin.radius_m + 1e-9  # at most half the limb's circumference
        for b in m.spec.beds[1:]:  # a second bed never touches the main one
            o = b.outline_uv(720)
            assert bed.radius_s(o[:, 0], o[:, 1]).min() > 1.0
        # the sweep: ±30° both ways, 35–55 cm, head up
        c = np.array([T[:3, 3] for T in m.poses])
        dist = np.linalg.norm(c, axis=1)
        assert dist.min() >= 0.35 - 0.003 and dist.max() <= 0.55 + 0.003  # aim wander ≤ 5 mm
        d = c / dist[:, None]
        tx, ty = np.degrees(np.arctan2(d[:, 0], d[:, 2])), np.degrees(np.arctan2(d[:, 1], d[:, 2]))
        assert np.abs(tx).max() <= 30.6 and np.abs(ty).max() <= 30.6
        if m.frames >= 60:  # sparse samples may cut a corner of the path
            assert np.abs(tx).max() > 25 and np.abs(ty).max() > 25, (m.seed, p["sweep"])
        assert all((-T[:3, 1]) @ [0, 1, 0] > 0.5 for T in m.poses)


def test_draw_frequencies_follow_the_distributions(members):
    p = [m.params for m in members]
    n = len(p)
    share = lambda f: sum(1 for x in p if f(x)) / n  # noqa: E731
    # binomial 3σ bands for n = 100
    assert abs(share(lambda x: x["wall"] == "rim") - 0.5) < 0.14
    assert abs(share(lambda x: x["skin"] == "flat") - 0.25) < 0.12
    assert abs(share(lambda x: x["second_bed"] is not None) - 0.2) < 0.11
    assert {x["sweep"] for x in p} == set(SWEEPS) and {x["skin_tone"] for x in p} == {"light", "medium", "dark"}
    logs = np.log([x["long_axis_mm"] for x in p])
    assert abs(np.median(logs) - 0.5 * (np.log(10) + np.log(120))) < 0.35  # log-uniform, not uniform


def test_drawn_depth_is_the_beds_true_max_depth():
    for seed in (3, 4, 17):
        m = draw_member(seed)
        gt, _, _ = phantom_measurements(m.spec)
        assert gt["max_depth_mm"] == pytest.approx(m.params["depth_mm"], abs=2e-3)


def test_same_seed_same_member_and_frames_override_keeps_the_sweep():
    a, b = draw_member(11), draw_member(11)
    assert a.spec == b.spec and a.params == b.params
    assert all(np.array_equal(x, y) for x, y in zip(a.poses, b.poses))
    assert draw_member(12).spec != a.spec
    short = draw_member(11, frames=40)
    assert short.spec == a.spec and short.frames == 40 and short.params["frames_drawn"] == a.frames
    assert np.allclose(short.poses[0][:3, 3], a.poses[0][:3, 3], atol=0.01)  # the same start of the same path


def _numeric_area_mm2(spec) -> float:
    """Area of the main bed by Gauss–Legendre quadrature of |X_s × X_φ| — independent of the ground-truth mesh."""
    bed, skin = spec.main_bed, spec.skin
    x, w = np.polynomial.legendre.leggauss(400)
    t, wt = 0.5 * (x + 1), 0.5 * w
    k = 4.0  # s = 1 − (1 − t)^k takes out the rim's (1 − s)^(p − 1) slope singularity
    s = 1 - (1 - t) ** k
    phi = np.linspace(0, 2 * np.pi, 1200, endpoint=False)
    S, P = np.meshgrid(s, phi, indexing="ij")

    def X(ss, pp):
        u, v = bed.polar_uv(ss, pp)
        return skin.point(u, v, -bed.depth(u, v))

    def Xt(tt, pp):
        return X(1 - (1 - np.clip(tt, 0.0, 1.0)) ** k, pp)

    T, P = np.meshgrid(t, phi, indexing="ij")
    h = 1e-6  # in t, after the substitution the profile is smooth: (1 - t)^(k p) with k p ≥ 1.4
    Xd = (Xt(T + h, P) - Xt(T - h, P)) / (np.clip(T + h, 0, 1) - np.clip(T - h, 0, 1))[..., None]
    Xp = (X(S, P + h) - X(S, P - h)) / (2 * h)
    J = np.linalg.norm(np.cross(Xd, Xp), axis=-1)
    return float(np.sum(J * wt[:, None]) * (2 * np.pi / len(phi))) * 1e6


def _rim_member_seed() -> int:
    for s in range(200):
        p = draw_member(s, frames=1).params
        if p["wall"] == "rim" and p["wall_p"] < 0.6 and p["depth_mm"] > 3 and p["long_axis_mm"] < 40:
            return s
    raise AssertionError("no steep rim member in 200 seeds")


def test_rendered_member_ground_truth_and_files(tmp_path):
    from click.testing import CliRunner

    from woundview.cli import main

    seed = _rim_member_seed()
    out = tmp_path / "m"
    r = CliRunner().invoke(main, ["phantom", str(out), "--random", str(seed), "--frames", "2", "--json"])
    assert r.exit_code == 0, r.output
    fam = json.loads((out / "gt" / "family.json").read_text())
    assert fam["seed"] == seed and fam["frames"] == 2 and fam == draw_member(seed, frames=2).params
    gt = read_ground_truth(out)
    assert gt.spec == spec_of(seed) and len(gt.masks) == 2 and len(gt.T_world_camera) == 2
    assert all(m.sum() > 50 for m in gt.masks.values())  # the wound is in view
    area = _numeric_area_mm2(gt.spec)
    assert gt.measurements["area_mm2"] == pytest.approx(area, rel=2e-4)
    # a vertical wall adds at least perimeter × depth × (something) beyond the flat footprint
    flat = _numeric_area_mm2(replace(gt.spec, beds=(replace(gt.spec.main_bed, depth_m=0.0),)))
    assert area - flat > 0.3 * gt.measurements["perimeter_mm"] * gt.measurements["max_depth_mm"]
    # a rerun of the same seed gives the same frames
    again = render_member(seed, frames=2, width=640, height=480)
    import cv2

    first = cv2.imread(str(sorted((out / "color").glob("*.png"))[1]))[..., ::-1]
    assert np.array_equal(again.capture.frames[1].color, first)
    assert r.output and json.loads(r.output)["family"]["seed"] == seed
    # --random with --wound is a usage error
    bad = CliRunner().invoke(main, ["phantom", str(tmp_path / "x"), "--random", "1", "--wound", "flat"])
    assert bad.exit_code == 2


def test_undermined_member_folds_over_its_bed():
    from woundview.phantom import render_phantom

    spec = PRESETS["undermined"]
    pc = render_phantom(spec, frames=1, width=320, height=240, markers=False)
    gt = pc.gt.measurements
    um = gt["undermining"]
    assert 0.1 * gt["area_mm2"] < um["covered_area_mm2"] < 0.4 * gt["area_mm2"]
    assert um["covered_area_mm2"] + um["opening_area_mm2"] == pytest.approx(gt["area_mm2"], rel=1e-6)
    # looking straight down, the mask is the opening only: fewer pixels than the whole bed's footprint
    from woundview.types import invert_rigid

    T = invert_rigid(pc.gt.T_world_camera[0])
    K = pc.capture.intrinsics
    o = spec.main_bed.outline_uv(2000)
    pts = spec.skin.point(o[:, 0], o[:, 1], 0.0) @ T[:3, :3].T + T[:3, 3]
    px = K.project(pts)
    import cv2

    full = np.zeros((K.height, K.width), np.uint8)
    cv2.fillPoly(full, [np.round(px).astype(np.int32)], 1)
    seen = pc.gt.masks[0]
    assert seen.sum() < 0.9 * full.sum() and (seen & (full == 0)).sum() < 0.05 * seen.sum()
    # the lip really lies over the bed: depth there is the skin's, not the bed's
    z = pc.capture.frames[0].depth_m
    lip = (full == 1) & ~seen & (z > 0)
    assert lip.sum() > 0.1 * full.sum()
    zs = pts[:, 2].mean()
    assert abs(np.median(z[lip]) - zs) < 0.002
