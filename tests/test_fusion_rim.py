"""fusion.rim_steepness's fast paths give what the straightforward code gave (the speed work kept the numbers)."""

from __future__ import annotations

import numpy as np
import pytest

from woundview.fusion import _dilate, _erode, _rim_samples, rim_steepness
from woundview.types import CameraIntrinsics, RGBDFrame


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_opencv_morphology_is_scipy_binary_morphology(seed):
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    m = ndimage.binary_opening(rng.random((120, 160)) < 0.55, iterations=2)
    m[:7, 30:60] = True  # a wound cut by the image border: the erosion's outside is background
    m[50:70, -3:] = True
    for it in (1, 2, 5, 9):
        np.testing.assert_array_equal(_dilate(m, it), ndimage.binary_dilation(m, iterations=it))
        np.testing.assert_array_equal(_erode(m, it), ndimage.binary_erosion(m, iterations=it))


def _loop_reference(pts, inside, samples, cam, neighbours, inside_m):
    """The per-sample loop rim_steepness ran before it was vectorised."""
    angles, drops = [], []
    for s, nb in zip(samples, neighbours):
        nb = np.asarray(nb, int)
        out, inn = pts[nb[~inside[nb]]], pts[nb[inside[nb]]]
        if len(out) < 10 or len(inn) < 5:
            continue
        c = out.mean(axis=0)
        n = np.linalg.svd(out - c, full_matrices=False)[2][2]
        if n @ (cam - c) < 0:
            n = -n
        below = (c - inn) @ n
        rel = inn - s
        dist = np.linalg.norm(rel - np.outer(rel @ n, n), axis=1)
        sel = (dist >= inside_m[0]) & (dist <= inside_m[1])
        if sel.sum() < 5:
            continue
        drop = float(np.median(below[sel]))
        drops.append(drop)
        angles.append(float(np.degrees(np.arctan2(max(drop, 0.0), float(np.median(dist[sel]))))))
    return angles, drops


def _pit_view(depth_mm=3.0, radius_px=80, noise_m=0.0002, seed=0):
    """A tilted plane of skin 0.4 m away with a pit whose wall is steep; its mask; the camera."""
    rng = np.random.default_rng(seed)
    H, W = 480, 640
    intr = CameraIntrinsics(W, H, 600.0, 600.0, 319.5, 239.5)  # 0.67 mm a pixel at 0.4 m, like the phantoms
    v, u = np.mgrid[:H, :W]
    r = np.hypot(u - 340.0, v - 220.0)
    z = 0.4 + 0.0001 * (u - 320) + 0.001 * depth_mm * np.clip(4.0 * (1 - r / radius_px), 0, 1)
    z = (z + rng.normal(0, noise_m, z.shape)).astype(np.float32)
    z[rng.random(z.shape) < 0.02] = 0.0  # holes
    frame = RGBDFrame(np.zeros((H, W, 3), np.uint8), z, index=0)
    return frame, intr, r < radius_px


def test_vectorised_rim_samples_match_the_per_sample_loop():
    from scipy.spatial import cKDTree

    frame, intr, mask = _pit_view()
    d = frame.depth_m
    band = _dilate(mask, 8) & ~_erode(mask, 8) & (d > 0)
    v, u = np.nonzero(band)
    T = np.eye(4)
    T[:3, 3] = [0.01, -0.02, 0.005]
    pts = intr.backproject(u, v, d[v, u].astype(float)) + T[:3, 3]
    inside = mask[v, u]
    ring = band & ~mask & _dilate(mask, 1)
    rv, ru = np.nonzero(ring)
    samples = intr.backproject(ru[::3], rv[::3], d[rv[::3], ru[::3]].astype(float)) + T[:3, 3]
    samples = np.vstack([samples, [[5.0, 5.0, 5.0]]])  # a sample with no neighbours at all
    nbs = cKDTree(pts).query_ball_point(samples, 0.004)
    got = _rim_samples(pts, inside, samples, T[:3, 3], nbs, (0.0005, 0.002))
    want = _loop_reference(pts, inside, samples, T[:3, 3], nbs, (0.0005, 0.002))
    assert len(want[0]) > 50 and len(got[0]) == len(want[0])
    np.testing.assert_allclose(got[0], want[0], rtol=0, atol=1e-9)  # degrees
    np.testing.assert_allclose(got[1], want[1], rtol=0, atol=1e-12)  # metres
    # and the geometry: the wall's slope scales the drop (the wall is linear near the rim, so twice the depth
    # gives twice the drop), a pit-less skin gives none
    res = rim_steepness([(frame, np.eye(4), mask)], intr)
    frame6, _, _ = _pit_view(depth_mm=6.0)
    flat, _, _ = _pit_view(depth_mm=0.0)
    res6 = rim_steepness([(frame6, np.eye(4), mask)], intr)
    res0 = rim_steepness([(flat, np.eye(4), mask)], intr)
    assert res["samples"] > 50 and 0.1 < res["drop_mm_median"] < 0.4, res
    assert 1.7 < res6["drop_mm_median"] / res["drop_mm_median"] < 2.3, (res, res6)
    assert abs(res0["drop_mm_median"]) < 0.03 and res0["steepness_deg_median"] < 3, res0
