"""Rigid-transform helpers of registration: Kabsch, rotation angles, how far two transforms move points apart."""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from ..types import CameraIntrinsics, RGBDFrame, apply


def kabsch(P: np.ndarray, Q: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Rigid transform ``T`` (4×4) minimising Σ wᵢ‖T pᵢ − qᵢ‖² (Kabsch/Umeyama without scale).

    ``P`` (N, 3) are the source points, ``Q`` (N, 3) their targets; N ≥ 3 and
    not all on a line.  A reflection is never returned (det R = +1).
    """
    P = np.asarray(P, float)
    Q = np.asarray(Q, float)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape != Q.shape:
        raise InputError(f"kabsch: expected two (N, 3) arrays of the same shape, got {P.shape} and {Q.shape}")
    if len(P) < 3:
        raise InputError(f"kabsch: expected at least 3 point pairs, got {len(P)}")
    w = np.ones(len(P)) if weights is None else np.asarray(weights, float)
    if w.shape != (len(P),) or np.any(w < 0) or w.sum() <= 0:
        raise InputError("kabsch: weights must be (N,) non-negative with a positive sum")
    w = w / w.sum()
    mp, mq = w @ P, w @ Q
    H = (P - mp).T @ ((Q - mq) * w[:, None])
    U, S, Vt = np.linalg.svd(H)
    if S[1] < 1e-12 * max(S[0], 1e-300):
        raise InputError("kabsch: the points are collinear; the rotation is undetermined")
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = mq - R @ mp
    return T


def rotation_angle_rad(T: np.ndarray) -> float:
    c = (np.trace(np.asarray(T)[:3, :3]) - 1.0) / 2.0
    return float(math.acos(max(-1.0, min(1.0, c))))


def _mean_shift_m(T_a: np.ndarray, T_b: np.ndarray, points: np.ndarray) -> float:
    """Mean distance between the images of ``points`` under two transforms."""
    return float(np.linalg.norm(apply(T_a, points) - apply(T_b, points), axis=1).mean())


def _sample_points(frame: RGBDFrame, intr: CameraIntrinsics, step: int = 16, depth_max_m: float = 3.0) -> np.ndarray:
    d = frame.depth_m[::step, ::step]
    v, u = np.nonzero((d > 0) & (d < depth_max_m))
    return intr.backproject(u * step, v * step, d[v, u])


def _max_displacement_m(T_a: np.ndarray, T_b: np.ndarray, points: np.ndarray) -> float:
    if not len(points):
        return 0.0
    return float(np.linalg.norm(apply(T_a, points) - apply(T_b, points), axis=1).max())
