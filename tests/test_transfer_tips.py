"""Label transfer at a thin wound's tips: a 16 × 4 mm ellipse on a plane, seen by four analytic keyframes.

The answer is known: the mesh vertices inside the ellipse (the length they span along the long axis).  Averaging the projection vote over the
mesh's 1-ring and cutting it at 0.5 moves the cut inwards where the outline is convex (the tips):
the twiced vote (``TransferConfig.projection_twicing``) puts that bias back.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from _measure_shapes import (
    THIN_DIST,
    THIN_K,
    THIN_THETA,
    grid_mesh,
    look_at_plane,
    thin_ellipse_inside,
    thin_ellipse_view,
)

from woundview.transfer import TransferConfig, transfer_labels

K, DIST, THETA = THIN_K, THIN_DIST, THIN_THETA
_inside, _look_at, _view = thin_ellipse_inside, look_at_plane, thin_ellipse_view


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
            cfg = replace(
                TransferConfig(),
                projection="replace",
                projection_twicing=twice is True,
                projection_smoothing=0 if twice == "unsmoothed" else 2,
            )
            lab = transfer_labels(mesh, views, K, config=cfg).labels.vertex_labels
            out.append(_long_extent(V, lab) - truth)
        errs[twice] = float(np.mean(out))
    # the unsmoothed vote keeps what the masks' pixels give (the tip radius is one pixel); the 1-ring
    # average loses ≈ 0.6 mm more of the length (both tips), the twiced average less than half of that
    plain, twiced = errs[False] - errs["unsmoothed"], errs[True] - errs["unsmoothed"]
    assert plain < -0.0003, errs
    assert abs(twiced) < 0.5 * abs(plain), errs
