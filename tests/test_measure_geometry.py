"""Measurements of analytic wound shapes against their closed-form values.

The shapes (``_measure_shapes``) put a ring of vertices exactly on the wound's edge, so these tests
measure the measurement (boundary, spline, cap, depth, volume, box), not the labelling; the
labelling's own bias is measured in ``test_measure_bias.py``.
"""

from __future__ import annotations

import numpy as np
import pytest
from _measure_shapes import bowl_on_cylinder, ellipse_perimeter, facing_pose, flat_ellipse, spherical_cap
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from woundview.errors import InputError, MeasurementError
from woundview.measure import (
    box_extents,
    measure_geometry,
    measure_wound,
    parse_head_direction,
    periodic_spline,
    savgol_wrap,
    spline_length,
)
from woundview.types import MEASUREMENT_KEYS, Mesh


def rel(v, exact):
    return (v - exact) / exact


def head_at(shape, theta):
    """A head direction at angle theta from the shape's local +x, in the skin plane (camera frame)."""
    T = shape.T_camera_local
    return np.cos(theta) * T[:3, 0] + np.sin(theta) * T[:3, 1]


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), a=st.floats(0.006, 0.03), ratio=st.floats(0.35, 1.0), theta=st.floats(0, np.pi))
# elongated tips, the smoothing's worst case: a 1 mm tip radius (it read −0.067 mm long before the extents
# came from the twiced curve) and the widest window (30 mm meshed at 1.5 mm: a 12 mm window, tip 3.7 mm)
@example(seed=1, a=0.0078125, ratio=0.352, theta=0.0)
@example(seed=4, a=0.03, ratio=0.35, theta=np.pi / 2)
def test_flat_ellipse_at_random_pose(seed, a, ratio, theta):
    rng = np.random.default_rng(seed)
    b = a * ratio
    sh = flat_ellipse(a, b, spacing=a / 20, T=facing_pose(rng))
    m = measure_wound(sh.mesh, sh.face_labels, head_direction=head_at(sh, theta)).measurements
    assert m.quality.status == "ok", m.quality.reasons
    A = np.pi * a * b * 1e6
    # an inscribed polygon never has more area than the ellipse: one-sided, within 0.3 %
    assert -3e-3 < rel(m.area_mm2, A) <= 1e-9
    assert abs(rel(m.perimeter_mm, ellipse_perimeter(a, b) * 1e3)) < 3e-3
    # the minimum-area rectangle: its area is 4ab; its sides are 2a × 2b unless the ellipse is nearly a
    # circle, where a tilted rectangle of almost the same area wins on the inscribed polygon
    tol = 0.02 + 2e-3 * a * 1e3
    assert m.box_length_mm * m.box_width_mm == pytest.approx(4e6 * a * b, rel=3e-3)
    assert m.box_length_mm <= 2e3 * a + tol and m.box_width_mm >= 2e3 * b - tol
    if ratio < 0.85:
        assert m.box_length_mm == pytest.approx(2e3 * a, abs=tol)
        assert m.box_width_mm == pytest.approx(2e3 * b, abs=tol)
    assert m.box_depth_mm < 1e-6
    # clinical extents of an ellipse along a direction at theta from its major axis
    L = 2e3 * np.sqrt(a**2 * np.cos(theta) ** 2 + b**2 * np.sin(theta) ** 2)
    W = 2e3 * np.sqrt(a**2 * np.sin(theta) ** 2 + b**2 * np.cos(theta) ** 2)
    assert m.length_mm == pytest.approx(L, abs=0.02 + 3e-3 * L)
    assert m.width_mm == pytest.approx(W, abs=0.02 + 3e-3 * W)
    assert m.max_depth_mm < 1e-4 and m.mean_depth_mm < 1e-4 and m.volume_mm3 < 1e-3


def test_flat_disk_reference_values():
    R = 0.015
    sh = flat_ellipse(R, R, spacing=0.0008)
    m = measure_wound(sh.mesh, sh.face_labels, head_direction="image-up").measurements
    assert -2e-3 < rel(m.area_mm2, np.pi * R * R * 1e6) <= 0
    assert abs(rel(m.perimeter_mm, 2e3 * np.pi * R)) < 2e-3
    for k in ("box_length_mm", "box_width_mm", "length_mm", "width_mm"):
        assert getattr(m, k) == pytest.approx(30.0, abs=0.05), k
    assert m.area_sdc_mm2 == pytest.approx(2.77 * m.uncertainty["area_mm2"])
    assert all(m.uncertainty[k] >= 0 for k in MEASUREMENT_KEYS)


def test_spherical_cap():
    R, h = 0.015, 0.004
    Rs = (R * R + h * h) / (2 * h)
    sh = spherical_cap(R, h, spacing=0.0006, T=facing_pose(np.random.default_rng(3)))
    m = measure_wound(sh.mesh, sh.face_labels, head_direction=head_at(sh, 0.3)).measurements
    assert m.quality.status == "ok", m.quality.reasons
    A = 2 * np.pi * Rs * h * 1e6
    V = np.pi * h * h * (3 * Rs - h) / 3 * 1e9
    # a triangulation inscribed in the sphere has less area, and less volume below the rim, than the cap
    assert -3e-3 < rel(m.area_mm2, A) <= 0
    assert -3e-3 < rel(m.volume_mm3, V) <= 0
    assert abs(rel(m.perimeter_mm, 2e3 * np.pi * R)) < 2e-3
    assert m.max_depth_mm == pytest.approx(4.0, abs=0.01)
    # the depth below the rim plane is uniform over a sphere's area (Archimedes): mean h/2
    assert m.mean_depth_mm == pytest.approx(2.0, rel=3e-3)
    assert m.box_length_mm == pytest.approx(30.0, abs=0.05)
    assert m.box_width_mm == pytest.approx(30.0, abs=0.05)
    assert m.box_depth_mm == pytest.approx(4.0, abs=0.01)
    assert m.length_mm == pytest.approx(30.0, abs=0.05)
    assert m.width_mm == pytest.approx(30.0, abs=0.05)


def _cylinder_bowl_area(R, h, Rc, n=200, weight_depth=False):
    """Oracle: the bowl's surface area (or ∫ depth dA with ``weight_depth``) by Gauss–Legendre
    quadrature of |S_s × S_y| over the unrolled disk."""
    x, w = np.polynomial.legendre.leggauss(n)
    rho = R * (x + 1) / 2
    wr = w * R / 2
    th = np.linspace(0, 2 * np.pi, 4 * n, endpoint=False)
    P, T = np.meshgrid(rho, th, indexing="ij")
    s, y = P * np.cos(T), P * np.sin(T)
    d = h * (1 - (s * s + y * y) / R**2)
    ds, dy = -2 * h * s / R**2, -2 * h * y / R**2
    r, phi = Rc - d, s / Rc
    # S = (r sin φ, y, r cos φ); S_s = (−d_s sin φ + r cos φ / Rc, 0, −d_s cos φ − r sin φ / Rc)
    Ss = np.stack([-ds * np.sin(phi) + r * np.cos(phi) / Rc, 0 * s, -ds * np.cos(phi) - r * np.sin(phi) / Rc])
    Sy = np.stack([-dy * np.sin(phi), np.ones_like(s), -dy * np.cos(phi)])
    dA = np.linalg.norm(np.cross(Ss, Sy, axis=0), axis=0)
    if weight_depth:
        dA = dA * d
    return float(np.sum(dA * P * wr[:, None]) * (2 * np.pi / len(th)))


@pytest.mark.parametrize("around", [True, False], ids=["head-around-limb", "head-along-limb"])
def test_bowl_on_cylinder(around):
    R, h, Rc = 0.015, 0.004, 0.04
    sh = bowl_on_cylinder(R, h, Rc, spacing=0.0006, T=facing_pose(np.random.default_rng(5), max_tilt_deg=30))
    head = sh.T_camera_local[:3, 0] if around else sh.T_camera_local[:3, 1]
    m = measure_wound(sh.mesh, sh.face_labels, head_direction=head).measurements
    assert m.quality.status == "ok", m.quality.reasons
    # the unrolled boundary is a circle of radius R on the cylinder (an isometry): 2πR
    assert abs(rel(m.perimeter_mm, 2e3 * np.pi * R)) < 3e-3
    # length and width along the skin: 2R whichever way the head is, the curvature unrolled
    assert m.length_mm == pytest.approx(30.0, abs=0.1)
    assert m.width_mm == pytest.approx(30.0, abs=0.1)
    # depth is radial (the cap's normal); volume between the cylinder and the bowl
    assert m.max_depth_mm == pytest.approx(4.0, abs=0.02)
    mean = _cylinder_bowl_area(R, h, Rc, weight_depth=True) / _cylinder_bowl_area(R, h, Rc)
    assert m.mean_depth_mm == pytest.approx(mean * 1e3, rel=5e-3)
    V = (np.pi * R * R * h / 2 - np.pi * R * R * h * h / (6 * Rc)) * 1e9
    assert m.volume_mm3 == pytest.approx(V, rel=5e-3)
    assert abs(rel(m.area_mm2, _cylinder_bowl_area(R, h, Rc) * 1e6)) < 3e-3


def test_box_depth_grows_with_limb_curvature_but_depth_does_not():
    """Why the clinical depth is not a box extent: a shallow wound on a thin limb has a deep box."""
    R, h = 0.015, 0.001
    thin = measure_wound(*_sm(bowl_on_cylinder(R, h, 0.025)), head_direction="image-up").measurements
    flat = measure_wound(*_sm(spherical_cap(R, h)), head_direction="image-up").measurements
    assert thin.box_depth_mm > 3 * flat.box_depth_mm
    # a 30 mm wound on a 50 mm limb spans 70° of it: the degree-4 polynomial cap is 0.1 mm off there
    assert thin.max_depth_mm == pytest.approx(1.0, abs=0.12)
    assert flat.max_depth_mm == pytest.approx(1.0, abs=0.005)


def _sm(sh):
    return sh.mesh, sh.face_labels


def _perturb(sh, T_new=None, perm_seed=None):
    V, F = sh.mesh.vertices_m, sh.mesh.faces
    labels = sh.face_labels
    head = sh.head_camera
    if T_new is not None:
        V = V @ T_new[:3, :3].T + T_new[:3, 3]
        head = T_new[:3, :3] @ head
    if perm_seed is not None:
        rng = np.random.default_rng(perm_seed)
        p = rng.permutation(len(V))
        inv = np.empty_like(p)
        inv[p] = np.arange(len(p))
        V = V[p]
        F = inv[F]
        fp = rng.permutation(len(F))
        F, labels = F[fp], labels[fp]
        F = np.roll(F, 1, axis=1)  # rotate each face's vertex order (keeps orientation)
    return Mesh(V, F), labels, head


@pytest.mark.parametrize(
    "make",
    [lambda: spherical_cap(0.012, 0.003, spacing=0.0008), lambda: bowl_on_cylinder(0.012, 0.003, 0.05, spacing=0.0008)],
    ids=["cap", "cylinder"],
)
def test_invariant_under_rigid_motion_and_reordering(make):
    sh = make()
    base = measure_wound(sh.mesh, sh.face_labels, head_direction=sh.head_camera).measurements.values()
    rng = np.random.default_rng(11)
    T = np.eye(4)
    # a small rigid motion that keeps the skin facing the camera
    T[:3, :3] = facing_pose(rng, max_tilt_deg=25)[:3, :3] @ facing_pose()[:3, :3].T
    T[:3, 3] = [0.01, -0.02, 0.03]
    for args in (_perturb(sh, T_new=T), _perturb(sh, perm_seed=4)):
        mesh, labels, head = args
        got = measure_wound(mesh, labels, head_direction=head).measurements.values()
        for k in MEASUREMENT_KEYS:
            assert got[k] == pytest.approx(base[k], rel=1e-4, abs=2e-3), k


def test_scaling():
    sh = spherical_cap(0.012, 0.003, spacing=0.0008)
    base = measure_wound(sh.mesh, sh.face_labels, head_direction=sh.head_camera).measurements
    s = 1.7
    big = measure_wound(
        Mesh(sh.mesh.vertices_m * s, sh.mesh.faces), sh.face_labels, head_direction=sh.head_camera
    ).measurements
    assert big.area_mm2 == pytest.approx(base.area_mm2 * s * s, rel=1e-9)
    assert big.volume_mm3 == pytest.approx(base.volume_mm3 * s**3, rel=2e-3)
    # the smoothing window and resampling step are physical lengths, so not exactly ×s
    for k in ("perimeter_mm", "length_mm", "width_mm", "box_length_mm", "max_depth_mm"):
        assert getattr(big, k) == pytest.approx(getattr(base, k) * s, rel=2e-3), k


def test_no_wound_faces_is_rejected_with_all_numbers_null():
    sh = flat_ellipse(0.01, 0.01, spacing=0.001)
    m = measure_wound(sh.mesh, np.zeros(sh.mesh.n_faces, bool)).measurements
    assert m.quality.status == "rejected"
    assert "no wound faces" in m.quality.reasons[0]
    assert all(v is None for v in m.values().values())
    d = m.to_dict()
    assert d["area_sdc_mm2"] is None and all(v is None for v in d["uncertainty"].values())


def test_tiny_bed_is_rejected():
    sh = flat_ellipse(0.01, 0.01, spacing=0.001)
    labels = np.zeros(sh.mesh.n_faces, bool)
    labels[0] = True
    m = measure_wound(sh.mesh, labels).measurements
    assert m.quality.status == "rejected" and "face" in m.quality.reasons[0]


def test_measure_geometry_raises_why_there_is_no_measurement():
    """measure_geometry raises MeasurementError with the reason (measure_wound turns it into a rejection); a bad
    bed choice stays the caller's InputError."""
    sh = flat_ellipse(0.01, 0.01, spacing=0.001)
    head = parse_head_direction("image-up")
    with pytest.raises(MeasurementError, match="no wound faces"):
        measure_geometry(sh.mesh, np.zeros(sh.mesh.n_faces, bool), head)
    labels = np.zeros(sh.mesh.n_faces, bool)
    labels[0] = True
    with pytest.raises(MeasurementError, match="face"):
        measure_geometry(sh.mesh, labels, head)
    with pytest.raises(InputError, match="bed rank"):
        measure_geometry(sh.mesh, labels, head, bed_rank=3)


def test_label_shape_is_checked():
    sh = flat_ellipse(0.01, 0.01, spacing=0.001)
    with pytest.raises(InputError, match="face labels"):
        measure_wound(sh.mesh, np.zeros(3, bool))


def test_second_bed_of_similar_size_lowers_confidence_and_is_reported():
    sh = flat_ellipse(0.01, 0.01, spacing=0.0008, margin=0.03)
    V = sh.mesh.vertices_m
    T = sh.T_camera_local
    local = (V - T[:3, 3]) @ T[:3, :3]
    cen = local[sh.mesh.faces].mean(axis=1)
    second = np.hypot(cen[:, 0] - 0.025, cen[:, 1]) < 0.008
    labels = sh.face_labels | second
    m = measure_wound(sh.mesh, labels).measurements
    assert m.quality.status == "low_confidence"
    assert any("several wound beds" in r for r in m.quality.reasons)
    assert m.extra["other_beds"]["count"] == 1
    assert m.extra["other_beds"]["areas_mm2"][0] == pytest.approx(np.pi * 64, rel=0.1)
    assert m.area_mm2 == pytest.approx(np.pi * 100, rel=0.01)
    # choosing the other bed measures it
    other = measure_wound(sh.mesh, labels, bed_rank=1).measurements
    assert other.area_mm2 == pytest.approx(np.pi * 64, rel=0.1)


def test_head_direction_parsing():
    assert parse_head_direction("image-up").vector_camera == (0.0, -1.0, 0.0)
    assert parse_head_direction("image-right").vector_camera == (1.0, 0.0, 0.0)
    v = parse_head_direction("0,3,4").vector_camera
    assert v == pytest.approx((0, 0.6, 0.8))
    for bad in ("up", "1,2", "0,0,0", "a,b,c"):
        with pytest.raises(InputError, match="head direction"):
            parse_head_direction(bad)


def test_savgol_matches_scipy():
    from scipy.signal import savgol_filter

    rng = np.random.default_rng(0)
    p = rng.normal(size=(101, 3))
    for win, order in ((5, 2), (11, 3), (21, 2)):
        np.testing.assert_allclose(
            savgol_wrap(p, win, order), savgol_filter(p, win, order, axis=0, mode="wrap"), atol=1e-12
        )


def test_spline_length_of_a_circle():
    a = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    p = np.stack([np.cos(a), np.sin(a), 0 * a], 1) * 0.02
    assert spline_length(periodic_spline(p)) == pytest.approx(2 * np.pi * 0.02, rel=1e-6)


def test_box_extents_against_trimesh():
    import trimesh

    rng = np.random.default_rng(2)
    for _ in range(3):
        ext = rng.uniform(0.005, 0.04, 3)
        pts = rng.uniform(-0.5, 0.5, (400, 3)) * ext
        pts = np.vstack([pts, np.array(np.meshgrid([-0.5, 0.5], [-0.5, 0.5], [-0.5, 0.5])).reshape(3, -1).T * ext])
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        pts = pts @ R.T
        ours = box_extents(pts)
        np.testing.assert_allclose(ours, np.sort(ext)[::-1], rtol=1e-6)
        _, theirs = trimesh.bounds.oriented_bounds(pts)
        assert np.prod(ours) <= np.prod(theirs) * (1 + 1e-6)


def test_steep_walls_are_flagged_and_their_fraction_is_analytic():
    """A deep spherical cap: the area steeper than 60° is 2πRs²(cos 60° − cos θrim) of 2πRs²(1 − cos θrim).

    The height-field surface rounds such walls off (sd phantom: area −10 %), so the result must not be
    ``ok``; a shallow cap (max slope 30°) has no steep wall and is not flagged.
    """
    R, h = 0.015, 0.9 * 0.015
    Rs = (R**2 + h**2) / (2 * h)
    cos_rim = np.sqrt(1 - (R / Rs) ** 2)
    expected = (0.5 - cos_rim) / (1 - cos_rim)
    sh = spherical_cap(R, h, spacing=0.0005)
    out = measure_wound(sh.mesh, sh.face_labels, head_direction="image-up")
    frac = out.measurements.extra["bed"]["steep_wall_fraction"]
    assert frac == pytest.approx(expected, abs=0.04)
    assert out.measurements.quality.status == "low_confidence"
    assert any("steep wound walls" in r for r in out.measurements.quality.reasons)
    shallow = measure_wound(*_sm(spherical_cap(R, 0.004)), head_direction="image-up").measurements
    assert shallow.extra["bed"]["steep_wall_fraction"] == 0.0
    assert not any("steep" in r for r in shallow.quality.reasons)


@pytest.mark.parametrize("Rc, wraps", [(0.06, False), (0.04, False), (0.016, True)])
def test_a_wound_wrapped_round_a_limb_says_how_far_the_skin_turns(Rc, wraps):
    # a 30 mm bowl around a limb of radius Rc: the skin turns by 2R/Rc across it (0.5, 0.75, 1.9 rad), measured
    # on the skin cap; over 90° (a wound wider than a quarter of the limb's circumference) the extent along that
    # turn is not vouched for on a reconstructed surface (session 7), and the other extent keeps its verdict
    R, h = 0.015, 0.003
    sh = bowl_on_cylinder(
        R, h, Rc, spacing=0.0006, margin=0.006, T=facing_pose(np.random.default_rng(5), max_tilt_deg=20)
    )
    head = sh.T_camera_local[:3, 1]  # along the limb: the width goes round it
    m = measure_wound(sh.mesh, sh.face_labels, head_direction=head, reconstructed=True).measurements
    turn = m.extra["skin_cap"]["turn_deg"]
    assert turn["width"] == pytest.approx(np.degrees(2 * R / Rc), abs=0.1 * np.degrees(2 * R / Rc)), turn
    assert turn["length"] < 10.0, turn  # along the limb: straight (the cap a little off on the thinnest)
    reason = "across the wound's width"
    assert any(reason in r for r in m.quality.by_measure["width_mm"].reasons) == wraps
    assert not any("across the wound's" in r for r in m.quality.by_measure["length_mm"].reasons)
    if wraps:
        assert m.quality.by_measure["width_mm"].status == "low_confidence"
        from woundview.ui.words import plain_reason

        (r,) = [r for r in m.quality.by_measure["width_mm"].reasons if reason in r]
        assert plain_reason(r).startswith("The wound wraps round")
        # an exact surface (not reconstructed) reports the turn but keeps its verdict
        exact = measure_wound(sh.mesh, sh.face_labels, head_direction=head).measurements
        assert exact.extra["skin_cap"]["turn_deg"]["width"] == pytest.approx(turn["width"], abs=1e-6)
        assert not any(reason in r for r in exact.quality.by_measure["width_mm"].reasons)
