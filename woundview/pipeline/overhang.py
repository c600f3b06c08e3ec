"""The undermined-wall check of ``measure``: is part of the wound bed hidden under skin (an overhanging lip)?"""

from __future__ import annotations

import numpy as np

from ..measure.skin_cap import SkinCap
from ..transfer import KeyframeView
from ..types import CameraIntrinsics

#: the overhang rule (measured on the undermined member and the family, docs/measurements.md)
OVERHANG_MIN_DEPTH_M = 0.002  # only bed points this far below the skin cap count (the rim's own noise is ±1 mm)
OVERHANG_SKIN_TOL_M = 0.0015  # "skin seen there": the other keyframe's depth within this of the cap's foot point
OVERHANG_MARGIN_M = 0.001  # and the foot point this far outside that keyframe's mask (its edge may be off)
OVERHANG_LIMIT = 0.005  # more than this fraction of the deep bed points under seen skin → undermined
OVERHANG_MIN_POINTS = 30
OVERHANG_MARGIN_PX = 1.5  # and never less than this: a foot point on the rim rounds to a pixel just outside


def detect_overhang(views: list[KeyframeView], intrinsics: CameraIntrinsics, cap: SkinCap, *, step: int = 1) -> dict:
    """Is part of the wound bed hidden under skin (an undermined, overhanging wall)?

    A height-field wound has nothing above its bed but air: the point of the skin cap straight
    above any bed point (its foot point along the cap's normal) lies inside the wound's opening, so
    every other keyframe either sees down into the wound there or sees the bed.  Under an
    overhanging lip, a keyframe looking in at an angle sees bed whose foot point lies under the lip —
    and the other keyframes see *skin* there, at the skin's level, outside their masks.  Counted:
    bed pixels (every ``step``-th) deeper than ``OVERHANG_MIN_DEPTH_M`` below the cap whose foot
    point another keyframe sees as skin (depth within ``OVERHANG_SKIN_TOL_M``, at least
    ``OVERHANG_MARGIN_M`` outside its mask).
    """
    import cv2

    from ..types import invert_rigid

    K = intrinsics
    prep = []
    for v in views:
        dist = cv2.distanceTransform((~v.mask).astype(np.uint8), cv2.DIST_L2, 3)
        prep.append((v, invert_rigid(v.T_reference_keyframe), dist))
    total, hidden = 0, 0
    pairs: dict[tuple[int, int], int] = {}
    for b, (vb, _, _) in enumerate(prep):
        rows, cols = np.nonzero(vb.mask & (vb.depth_m > 0))
        rows, cols = rows[::step], cols[::step]
        if not len(rows):
            continue
        P = K.backproject(cols.astype(float), rows.astype(float), vb.depth_m[rows, cols].astype(float))
        T = vb.T_reference_keyframe
        P = P @ T[:3, :3].T + T[:3, 3]
        d, foot = cap.depth_below(cap.to_local(P))
        deep = d > OVERHANG_MIN_DEPTH_M
        if not deep.any():
            continue
        Q = cap.to_world(foot[deep])
        total += int(deep.sum())
        hit = np.zeros(len(Q), bool)
        for a, (va, T_a_ref, dist) in enumerate(prep):
            if a == b:
                continue
            Qa = Q @ T_a_ref[:3, :3].T + T_a_ref[:3, 3]
            z = Qa[:, 2]
            uv = K.project(Qa)
            u, v = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
            ok = (z > 0) & (u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)
            idx = np.flatnonzero(ok)
            za = va.depth_m[v[idx], u[idx]]
            px_m = z[idx] / K.fx
            seen_skin = (
                (za > 0)
                & (np.abs(za - z[idx]) < OVERHANG_SKIN_TOL_M)
                & ~va.mask[v[idx], u[idx]]
                & (dist[v[idx], u[idx]] >= np.maximum(OVERHANG_MARGIN_PX, OVERHANG_MARGIN_M / px_m))
            )
            new = idx[seen_skin & ~hit[idx]]
            if len(new):
                pairs[(vb.index, va.index)] = pairs.get((vb.index, va.index), 0) + len(new)
            hit[idx[seen_skin]] = True
        hidden += int(hit.sum())
    frac = hidden / total if total else 0.0
    worst = max(pairs, key=pairs.get) if pairs else None
    return {
        "detected": bool(total and hidden >= OVERHANG_MIN_POINTS and frac > OVERHANG_LIMIT),
        "fraction": round(frac, 5),
        "hidden_points": hidden,
        "deep_points": total,
        "min_depth_mm": OVERHANG_MIN_DEPTH_M * 1e3,
        "limit": OVERHANG_LIMIT,
        "worst_pair": list(worst) if worst else None,
    }
