"""Label transfer on keyframes rendered analytically: a flat skin with a disk wound seen from 4 poses."""

from __future__ import annotations

import numpy as np
import pytest
from _plane_scene import DIST, R_WOUND, K, look_at, render_plane_view, skin_mesh, sweep

from woundview.errors import InputError
from woundview.measure import measure_wound
from woundview.transfer import (
    KeyframeView,
    TransferConfig,
    face_labels_from_vertices,
    transfer_labels,
    wound_touches_border,
)
from woundview.types import CameraIntrinsics, invert_rigid


def test_render_helper_is_consistent():
    v = sweep(1)[0]
    assert v.depth_m[120, 160] == pytest.approx(DIST, rel=1e-6)
    # the disk's radius in pixels at the centre view: R·f/z
    assert v.mask[120].sum() == pytest.approx(2 * R_WOUND * 300 / DIST, abs=2)


def test_transfer_recovers_a_disk():
    mesh, P, _ = skin_mesh()
    res = transfer_labels(mesh, sweep(), K, config=TransferConfig(pixel_stride=1))
    inside = np.hypot(P[:, 0], P[:, 1]) < R_WOUND
    wrong = res.labels.vertex_labels != inside
    # only vertices within a point spacing (≈1 mm at 0.3 m) of the edge may disagree
    d_edge = np.abs(np.hypot(P[:, 0], P[:, 1]) - R_WOUND)
    assert d_edge[wrong].max(initial=0) < 0.0015
    m = measure_wound(mesh, res.labels, transfer=res).measurements
    assert m.area_mm2 == pytest.approx(np.pi * R_WOUND**2 * 1e6, rel=0.03)
    assert m.quality.status == "ok", m.quality.reasons
    # four consistent keyframes: the leave-one-out spread is small, and it is part of the uncertainty
    assert m.extra["uncertainty_terms"]["jackknife"]["area_mm2"] is not None
    assert m.uncertainty["area_mm2"] < 0.03 * m.area_mm2
    dg = res.diagnostics
    assert all(k.agreement_iou > 0.9 for k in dg.keyframes)
    assert dg.border_cut == [] and dg.coverage == 1.0


def test_vote_of_a_subset_equals_a_fresh_transfer_of_that_subset():
    mesh, _, _ = skin_mesh(spacing=0.0015)
    views = sweep()
    full = transfer_labels(mesh, views, K)
    for leave in range(len(views)):
        sub = [v for i, v in enumerate(views) if i != leave]
        fresh = transfer_labels(mesh, sub, K)
        revoted = full.votes.vertex_votes([i for i in range(len(views)) if i != leave])[0]
        np.testing.assert_allclose(revoted, fresh.labels.vertex_votes, atol=1e-12)


def test_a_disagreeing_mask_lowers_confidence_and_raises_uncertainty():
    mesh, _, _ = skin_mesh(spacing=0.0015)
    good = sweep()
    bad = list(good)
    v = bad[2]
    shifted = render_plane_view(v.T_reference_keyframe, v.index, centre=(0.012, 0.0))
    bad[2] = shifted
    r_good = transfer_labels(mesh, good, K)
    r_bad = transfer_labels(mesh, bad, K)
    m_good = measure_wound(mesh, r_good.labels, transfer=r_good).measurements
    m_bad = measure_wound(mesh, r_bad.labels, transfer=r_bad).measurements
    assert m_bad.quality.status == "low_confidence"
    assert any("masks disagree" in r for r in m_bad.quality.reasons)
    jb = m_bad.extra["uncertainty_terms"]["jackknife"]["area_mm2"]
    jg = m_good.extra["uncertainty_terms"]["jackknife"]["area_mm2"]
    assert jb > 3 * jg
    assert m_bad.uncertainty["area_mm2"] > m_good.uncertainty["area_mm2"]


def test_border_cut_keyframe_is_flagged_and_down_weighted():
    mesh, _, _ = skin_mesh(spacing=0.0015)
    views = sweep()
    # a camera close enough that the 30 mm wound overflows its image
    near = render_plane_view(look_at(np.array([0.01, 0.0, 0.27]), np.array([0.01, 0.0, DIST])), 9)
    assert wound_touches_border(near.mask)
    res = transfer_labels(mesh, views + [near], K)
    d = {k.index: k for k in res.diagnostics.keyframes}
    assert d[9].border_cut and d[9].weight == 0.5 and not d[0].border_cut
    m = measure_wound(mesh, res.labels, transfer=res).measurements
    assert any("cut by the image border" in r for r in m.quality.reasons)


def test_pose_is_used():
    """A keyframe with a wrong pose puts its wound elsewhere: the consensus ignores a lone outlier,
    a wrong pose on every view moves the wound."""
    mesh, P, _ = skin_mesh(spacing=0.0015)
    views = sweep()
    shift = np.eye(4)
    shift[0, 3] = 0.01
    moved = [KeyframeView(v.index, v.depth_m, v.mask, shift @ v.T_reference_keyframe) for v in views]
    res = transfer_labels(mesh, moved, K)
    c = P[res.labels.vertex_labels].mean(axis=0)
    assert c[0] == pytest.approx(0.01, abs=0.001) and abs(c[1]) < 0.001


def test_face_rules():
    faces = np.array([[0, 1, 2], [1, 2, 3], [2, 3, 4]])
    vl = np.array([True, True, False, False, False])
    assert face_labels_from_vertices(faces, vl, "majority").tolist() == [True, False, False]
    assert face_labels_from_vertices(faces, vl, "all").tolist() == [False, False, False]
    assert face_labels_from_vertices(faces, vl, "any").tolist() == [True, True, False]


def test_bad_inputs():
    mesh, _, _ = skin_mesh(spacing=0.003)
    with pytest.raises(InputError, match="no keyframes"):
        transfer_labels(mesh, [], K)
    v = sweep(1)[0]
    with pytest.raises(InputError, match="mask"):
        KeyframeView(0, v.depth_m, v.mask[:10], np.eye(4))
    with pytest.raises(InputError, match="intrinsics"):
        transfer_labels(mesh, [v], CameraIntrinsics(100, 100, 100.0, 100.0, 50.0, 50.0))
    with pytest.raises(InputError, match="face_rule"):
        TransferConfig(face_rule="most")


def test_empty_masks_give_no_wound():
    mesh, _, _ = skin_mesh(spacing=0.003)
    views = [KeyframeView(v.index, v.depth_m, np.zeros_like(v.mask), v.T_reference_keyframe) for v in sweep()]
    res = transfer_labels(mesh, views, K)
    assert not res.labels.face_labels.any()
    m = measure_wound(mesh, res.labels, transfer=res).measurements
    assert m.quality.status == "rejected"
    assert invert_rigid(np.eye(4)).shape == (4, 4)


def test_projection_vote_reads_the_mask_only_where_the_keyframe_sees_the_vertex():
    from woundview.transfer import KeyframeView, _projected_mask
    from woundview.types import CameraIntrinsics

    K = CameraIntrinsics(width=64, height=48, fx=60.0, fy=60.0, cx=31.5, cy=23.5)
    depth = np.full((48, 64), 0.40, np.float32)
    depth[:, 60:] = 0.0  # no reading on the right edge
    mask = np.zeros((48, 64), bool)
    mask[:, :32] = True  # the left half is wound
    view = KeyframeView(0, depth, mask, np.eye(4))
    x_left, x_right = (10 - 31.5) / 60 * 0.4, (40 - 31.5) / 60 * 0.4
    x_edge = (62 - 31.5) / 60 * 0.4
    pts = np.array(
        [
            [x_left, 0, 0.40],
            [x_right, 0, 0.40],
            [x_left, 0, 0.41],
            [x_edge, 0, 0.40],
            [x_left, 0, 0.402],
            [5.0, 0, 0.40],
            [0, 0, -0.1],
        ]
    )
    got = _projected_mask(pts, view, K, tolerance_m=0.003)
    # wound, skin, hidden 10 mm behind the surface read there, no depth reading, within the tolerance,
    # outside the image, behind the camera
    assert got[0] == 1.0 and got[1] == 0.0 and got[4] == 1.0
    assert np.isnan(got[2]) and np.isnan(got[3]) and np.isnan(got[5]) and np.isnan(got[6])
