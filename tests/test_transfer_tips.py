"""Label transfer at a thin wound's tips: a 16 × 4 mm ellipse on a plane, seen by four analytic keyframes.

The answer is known: the mesh vertices inside the ellipse (the length they span along the long axis).  Averaging the projection vote over the
mesh's 1-ring and cutting it at 0.5 moves the cut inwards where the outline is convex (the tips):
the twiced vote (``TransferConfig.projection_twicing``) puts that bias back.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from _measure_shapes import grid_mesh
from woundview.transfer import KeyframeView, TransferConfig, transfer_labels
from woundview.types import CameraIntrinsics

K = CameraIntrinsics(320, 240, 600.0, 600.0, 159.5, 119.5)  # 0.5 mm pixels at 0.3 m
DIST = 0.3
A_HALF, B_HALF = 0.008, 0.002  # a 16 × 4 mm ellipse: tip radius b²/a = 0.5 mm
THETA = 0.3  # the long axis's angle to the image's x axis


def _inside(x, y):
    c, s = np.cos(THETA), np.sin(THETA)
    u, v = c * x + s * y, -s * x + c * y
    return (u / A_HALF) ** 2 + (v / B_HALF) ** 2 < 1.0


def _look_at(eye):
    z = np.array([0.0, 0.0, DIST]) - eye
    z /= np.linalg.norm(z)
    x = np.cross([0.0, -1.0, 0.0], z)
    x = -x / np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = eye
    return T


def _view(T, index):
    vv, uu = np.mgrid[0:K.height, 0:K.width]
    rays = np.stack([(uu - K.cx) / K.fx, (vv - K.cy) / K.fy, np.ones_like(uu, float)], -1) @ T[:3, :3].T
    s = (DIST - T[2, 3]) / rays[..., 2]
    P = T[:3, 3] + s[..., None] * rays
    return KeyframeView(index, s.astype(np.float32), _inside(P[..., 0], P[..., 1]), T)


def _long_extent(V, lab):
    u = np.cos(THETA) * V[lab, 0] + np.sin(THETA) * V[lab, 1]
    return float(np.ptp(u))


def test_twiced_projection_vote_keeps_a_thin_tip():
    eyes = [np.zeros(3)] + [np.array([0.04 * np.cos(a), 0.04 * np.sin(a), 0.01]) for a in (0.4, 2.5, 4.6)]
    views = [_view(_look_at(e), i) for i, e in enumerate(eyes)]
    T = np.eye(4)
    T[:3, 3] = [0, 0, DIST]
    errs = {}
    for twice in ("unsmoothed", False, True):
        out = []
        for seed in range(3):
            mesh = grid_mesh(0.015, 0.0005, T=T, jitter=0.3, rng=np.random.default_rng(seed))[0]
            V = mesh.vertices_m
            truth = _long_extent(V, _inside(V[:, 0], V[:, 1]))
            cfg = replace(TransferConfig(), projection="replace", projection_twicing=twice is True,
                          projection_smoothing=0 if twice == "unsmoothed" else 2)
            lab = transfer_labels(mesh, views, K, config=cfg).labels.vertex_labels
            out.append(_long_extent(V, lab) - truth)
        errs[twice] = float(np.mean(out))
    # the unsmoothed vote keeps what the masks' pixels give (the tip radius is one pixel); the 1-ring
    # average loses ≈ 0.6 mm more of the length (both tips), the twiced average less than half of that
    plain, twiced = errs[False] - errs["unsmoothed"], errs[True] - errs["unsmoothed"]
    assert plain < -0.0003, errs
    assert abs(twiced) < 0.5 * abs(plain), errs
