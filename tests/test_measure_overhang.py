"""The overhang rule: bed seen by one keyframe under skin that another sees at the skin's level."""

from __future__ import annotations

import numpy as np
import pytest

from woundview.pipeline.overhang import detect_overhang
from woundview.transfer import KeyframeView
from woundview.types import CameraIntrinsics

K = CameraIntrinsics(640, 480, 615.0, 615.0, 319.5, 239.5)  # a D435's colour camera: 0.73 mm a pixel at 45 cm
Z_SKIN = 0.45


class PlaneCap:
    """The skin cap z = 0.45 m in the reference camera frame, normal toward the camera."""

    def to_local(self, p):
        return np.stack([p[:, 0], p[:, 1], Z_SKIN - p[:, 2]], axis=1)

    def to_world(self, q):
        return np.stack([q[:, 0], q[:, 1], Z_SKIN - q[:, 2]], axis=1)

    def depth_below(self, q):
        return -q[:, 2], np.stack([q[:, 0], q[:, 1], np.zeros(len(q))], axis=1)


def _view(index, seen_m, depth_m=0.006, *, through_opening=True):
    """A square-on view of skin at 0.45 m over a flat bed ``depth_m`` deeper with a vertical wall.
    ``through_opening``: the view looks through an opening of radius ``seen_m`` in the skin (rays past its
    floor's reach meet the wall); else it sees the floor out to ``seen_m`` (looking in under a lip)."""
    v, u = np.mgrid[0 : K.height, 0 : K.width]
    r = np.maximum(np.hypot(u - K.cx, v - K.cy), 1e-6)
    z_bed = Z_SKIN + depth_m
    if through_opening:
        mask = r * Z_SKIN / K.fx < seen_m
        z = np.minimum(z_bed, seen_m * K.fx / r)  # the floor, or the wall at seen_m
    else:
        mask = r * z_bed / K.fx < seen_m
        z = np.full(r.shape, z_bed)
    depth = np.where(mask, z, Z_SKIN).astype(np.float32)
    return KeyframeView(index, depth, mask, np.eye(4))


def test_bed_under_seen_skin_is_an_overhang():
    a = _view(0, 0.060)  # sees the 60 mm opening: skin over the lip around it
    b = _view(1, 0.070, through_opening=False)  # sees the floor 10 mm in under the lip
    r = detect_overhang([a, b], K, PlaneCap())
    assert r["detected"] and r["worst_pair"] == [1, 0]
    # B's floor beyond the opening and the margin (1.5 px, 1.1 mm) is hidden
    v, u = np.mgrid[0 : K.height, 0 : K.width]
    radius = np.hypot(u - K.cx, v - K.cy) * b.depth_m / K.fx
    ring = np.count_nonzero(b.mask & (radius > 0.060 + 1.5 * Z_SKIN / K.fx))
    assert r["hidden_points"] == pytest.approx(ring, rel=0.05)


def test_a_height_field_wound_is_not():
    a = _view(0, 0.060)
    b = _view(1, 0.060)  # the same opening, floor and vertical wall: every foot point lies inside the opening
    r = detect_overhang([a, b], K, PlaneCap())
    assert not r["detected"] and r["hidden_points"] == 0 and r["deep_points"] > 1000


def test_shallow_bed_does_not_count():
    a = _view(0, 0.060, depth_m=0.001)
    b = _view(1, 0.070, depth_m=0.001, through_opening=False)  # 1 mm: within the skin's noise, never counted
    r = detect_overhang([a, b], K, PlaneCap())
    assert not r["detected"] and r["deep_points"] == 0
