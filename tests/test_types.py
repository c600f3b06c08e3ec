"""The data model: construction checks, pixel-centre convention, pose algebra."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from woundview.errors import InputError
from woundview.types import (
    MEASUREMENT_KEYS,
    CameraIntrinsics,
    Capture,
    Measurements,
    Mesh,
    Pose,
    Quality,
    RGBDFrame,
    apply,
)


def _frame(i=0, h=4, w=5):
    return RGBDFrame(np.zeros((h, w, 3), np.uint8), np.ones((h, w), np.float32), index=i)


def test_intrinsics_rejects_bad_values():
    with pytest.raises(InputError, match="fx"):
        CameraIntrinsics(640, 480, -1.0, 500.0, 319.5, 239.5)
    with pytest.raises(InputError, match="width"):
        CameraIntrinsics(0, 480, 500.0, 500.0, 319.5, 239.5)


def test_pixel_centres_convention():
    """Integer pixel coordinates are pixel centres: the centre of a 640x480 image is (319.5, 239.5)."""
    K = CameraIntrinsics(640, 480, 500.0, 500.0, 319.5, 239.5)
    p = K.backproject(np.array([319.5]), np.array([239.5]), np.array([2.0]))
    np.testing.assert_allclose(p, [[0, 0, 2.0]])
    # projecting a point on the optical axis lands on the principal point
    np.testing.assert_allclose(K.project(np.array([[0.0, 0.0, 1.0]])), [[319.5, 239.5]])
    # halving the image keeps the image centre at the centre of the new pixel grid
    half = K.scaled(0.5)
    assert (half.width, half.height) == (320, 240)
    np.testing.assert_allclose([half.cx, half.cy], [159.5, 119.5])


def test_project_backproject_roundtrip():
    K = CameraIntrinsics(640, 480, 525.0, 520.0, 320.1, 241.3)
    rng = np.random.default_rng(0)
    u, v, z = rng.uniform(0, 640, 50), rng.uniform(0, 480, 50), rng.uniform(0.3, 2, 50)
    np.testing.assert_allclose(K.project(K.backproject(u, v, z)), np.stack([u, v], 1), atol=1e-9)


def test_open3d_json_is_column_major():
    K = CameraIntrinsics(640, 480, 525.0, 520.0, 319.5, 239.5)
    m = K.to_open3d_json()["intrinsic_matrix"]
    assert m[0] == 525.0 and m[4] == 520.0 and m[6] == 319.5 and m[7] == 239.5


def test_frame_checks_say_expected_and_actual():
    with pytest.raises(InputError, match="expected the same size"):
        RGBDFrame(np.zeros((4, 5, 3), np.uint8), np.zeros((4, 6), np.float32), index=0)
    with pytest.raises(InputError, match="uint8"):
        RGBDFrame(np.zeros((4, 5, 3), np.float32), np.zeros((4, 5), np.float32), index=0)
    with pytest.raises(InputError, match="float32"):
        RGBDFrame(np.zeros((4, 5, 3), np.uint8), np.zeros((4, 5), np.uint16), index=0)
    assert _frame(7).name == "000007"


def test_capture_checks_frame_size_against_intrinsics():
    K = CameraIntrinsics(5, 4, 5.0, 5.0, 2.0, 1.5)
    Capture([_frame(0), _frame(1)], K)
    with pytest.raises(InputError, match="expected 6x4"):
        Capture([_frame(0)], CameraIntrinsics(6, 4, 5.0, 5.0, 2.0, 1.5))
    with pytest.raises(InputError, match="bool"):
        Capture([_frame(0)], K, masks={0: np.zeros((4, 5), np.uint8)})


def _random_pose(seed):
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = rng.normal(size=3)
    return T


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 10_000))
def test_pose_algebra(a, b):
    T_w_c = Pose(_random_pose(a), "world", "camera")
    T_c_m = Pose(_random_pose(b), "camera", "marker")
    T_w_m = T_w_c @ T_c_m
    assert T_w_m.name == "T_world_marker"
    pts = np.random.default_rng(a).normal(size=(10, 3))
    np.testing.assert_allclose(T_w_m.apply(pts), T_w_c.apply(T_c_m.apply(pts)), atol=1e-9)
    np.testing.assert_allclose(T_w_c.inverse().apply(T_w_c.apply(pts)), pts, atol=1e-9)
    assert T_w_c.inverse().name == "T_camera_world"


def test_pose_rejects_non_rigid_and_unchained():
    with pytest.raises(InputError, match="rigid"):
        Pose(np.diag([1, 1, 2, 1.0]))
    with pytest.raises(InputError, match="do not chain"):
        Pose(np.eye(4), "a", "b") @ Pose(np.eye(4), "c", "d")


def test_mesh_checks_indices():
    with pytest.raises(InputError, match="indices"):
        Mesh(np.zeros((3, 3)), np.array([[0, 1, 3]]))
    m = Mesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]), np.array([[0, 1, 2]]))
    np.testing.assert_allclose(m.face_areas_m2(), [0.5])
    moved = m.transformed(_random_pose(3), "world")
    np.testing.assert_allclose(moved.face_areas_m2(), [0.5])
    np.testing.assert_allclose(moved.vertices_m, apply(_random_pose(3), m.vertices_m))


def test_rejected_measurements_carry_no_numbers():
    m = Measurements(
        area_mm2=123.0,
        perimeter_mm=40.0,
        uncertainty={"area_mm2": 1.0},
        quality=Quality("rejected", ["no wound found"]),
    )
    d = json.loads(m.to_json())
    assert d["schema"] == "woundview/measurements/1"
    assert all(d[k] is None for k in MEASUREMENT_KEYS)
    assert all(v is None for v in d["uncertainty"].values())
    assert d["quality"]["status"] == "rejected" and d["quality"]["reasons"] == ["no wound found"]
    # a rejection is never partial: every number is rejected with it, for the same reason
    assert d["quality"]["by_measure"] == {
        k: {"status": "rejected", "reasons": ["no wound found"]} for k in MEASUREMENT_KEYS
    }


def test_quality_only_downgrades():
    q = Quality()
    q.downgrade("low_confidence", "keyframe 2 dropped")
    q.downgrade("ok", "fine")
    assert q.status == "low_confidence" and "keyframe 2 dropped" in q.reasons
    with pytest.raises(InputError):
        Quality("great")
