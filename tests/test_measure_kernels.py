"""The measurement's geometric kernels against brute force and analytic answers.

``points_inside`` (which bed vertices lie inside the outline, for the box) sorts the points by height and
tests each edge against its own band only; ``SkinCap.depth_below`` solves the closest-point normal
equations in closed form.  Both must give what the definitions give.
"""

import numpy as np
import pytest

from woundview.measure import points_inside
from woundview.measure.skin_cap import SkinCap, _monomials


def _brute_inside(p2, poly):
    """Even-odd rule, every point against every edge (the definition)."""
    a, b = poly, np.roll(poly, -1, axis=0)
    x, y = p2[:, 0][:, None], p2[:, 1][:, None]
    cross = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = a[None, :, 0] + (y - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (b[None, :, 1] - a[None, :, 1])
    return (np.count_nonzero(cross & (x < xi), axis=1) % 2).astype(bool)


@pytest.mark.parametrize("seed", range(12))
def test_points_inside_equals_the_even_odd_definition(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 700))
    t = np.sort(rng.uniform(0, 2 * np.pi, n))
    r = 1 + 0.3 * np.clip(rng.standard_normal(n), -2, 2)  # star-shaped, often non-convex
    poly = np.c_[r * np.cos(t), r * np.sin(t)] * 0.02
    pts = rng.uniform(-0.03, 0.03, (int(rng.integers(1, 3000)), 2))
    if seed % 3 == 0:  # horizontal edges, points at the vertices' heights and on the vertices
        poly, pts = np.round(poly, 3), np.round(pts, 3)
        pts[: min(len(pts), n)] = poly[: min(len(pts), n)]
    assert np.array_equal(points_inside(pts, poly), _brute_inside(pts, poly))


def test_points_inside_a_circle_is_the_disc():
    t = np.linspace(0, 2 * np.pi, 1024, endpoint=False)
    poly = 0.02 * np.c_[np.cos(t), np.sin(t)]
    rng = np.random.default_rng(7)
    p = rng.uniform(-0.025, 0.025, (20000, 2))
    rad = np.hypot(p[:, 0], p[:, 1])
    got = points_inside(p, poly)
    clear = np.abs(rad - 0.02) > 0.02 * (1 - np.cos(np.pi / 1024)) + 1e-12  # beyond the chords' sagitta
    assert np.array_equal(got[clear], rad[clear] < 0.02)
    assert not points_inside(np.zeros((0, 2)), poly).any()


def _cap(coef, degree=2):
    assert len(coef) == len(_monomials(degree))
    return SkinCap(np.zeros(3), np.eye(3), np.asarray(coef, float), degree, 0.03, 1e-4, 100, 1.0)


def test_depth_below_a_tilted_plane_is_the_perpendicular_distance():
    mons = _monomials(2)
    coef = np.zeros(len(mons))
    coef[mons.index((0, 0))], coef[mons.index((1, 0))], coef[mons.index((0, 1))] = 0.001, 0.3 * 0.03, -0.2 * 0.03
    cap = _cap(coef)  # z = 0.001 + 0.3 x − 0.2 y (the polynomial works in x / scale)
    rng = np.random.default_rng(3)
    q = np.c_[rng.uniform(-0.03, 0.03, (500, 2)), rng.uniform(-0.01, 0.01, 500)]
    d, foot = cap.depth_below(q)
    n = np.array([-0.3, 0.2, 1.0]) / np.linalg.norm([-0.3, 0.2, 1.0])
    expect = (np.array([0, 0, 0.001]) - q) @ n  # positive below the plane
    assert np.allclose(d, expect, atol=1e-12)
    assert np.allclose(foot[:, 2], 0.001 + 0.3 * foot[:, 0] - 0.2 * foot[:, 1], atol=1e-12)


def test_depth_below_a_cylinder_limb_is_the_radial_distance():
    # a limb of radius R along x: z ≈ −y²/(2R) near the top; the closest point on the parabola, checked
    # against a dense search along y
    R = 0.06
    mons = _monomials(2)
    coef = np.zeros(len(mons))
    coef[mons.index((0, 2))] = -(0.03**2) / (2 * R)
    cap = _cap(coef)
    ys = np.linspace(-0.04, 0.04, 400001)
    zs = -(ys**2) / (2 * R)
    rng = np.random.default_rng(5)
    for y0, z0 in zip(rng.uniform(-0.025, 0.025, 20), rng.uniform(-0.012, 0.002, 20)):
        d, _ = cap.depth_below(np.array([[0.01, y0, z0]]))
        dist = np.sqrt((ys - y0) ** 2 + (zs - z0) ** 2).min()
        sign = 1.0 if -(y0**2) / (2 * R) >= z0 else -1.0
        assert d[0] == pytest.approx(sign * dist, abs=2e-7)


@pytest.mark.parametrize("degree", [1, 2, 3, 4])
def test_cap_height_and_gradient_are_the_polynomial_and_its_derivatives(degree):
    # the cap evaluates its polynomial from shared powers (no design matrix): against the monomials summed
    # term by term, and the gradient against central differences of that height
    rng = np.random.default_rng(degree)
    mons = _monomials(degree)
    coef = rng.normal(0, 0.002, len(mons))
    coef[int(rng.integers(len(mons)))] = 0.0  # a zero coefficient is skipped, not mis-indexed
    cap = _cap(coef, degree)
    x, y = rng.uniform(-0.04, 0.04, 300), rng.uniform(-0.04, 0.04, 300)
    s = cap.scale_m
    expect = sum(c * (x / s) ** i * (y / s) ** j for (i, j), c in zip(mons, coef))
    assert np.allclose(cap.height(x, y), expect, rtol=1e-12, atol=1e-15)
    h = 1e-6
    gx, gy = cap.gradient(x, y)
    assert np.allclose(gx, (cap.height(x + h, y) - cap.height(x - h, y)) / (2 * h), rtol=1e-6, atol=1e-9)
    assert np.allclose(gy, (cap.height(x, y + h) - cap.height(x, y - h)) / (2 * h), rtol=1e-6, atol=1e-9)
    # the least-squares design matrix is the same polynomial
    assert np.allclose(cap._design(x, y) @ coef, expect, rtol=1e-12, atol=1e-15)
    assert np.allclose(cap._design(x, y, 1, 0) @ coef, gx, rtol=1e-12, atol=1e-15)
    assert np.allclose(cap._design(x, y, 0, 1) @ coef, gy, rtol=1e-12, atol=1e-15)
