"""Registration by ArUco markers: corners detected, lifted to 3D on the depth around each marker, Kabsch over
the corners a keyframe shares with the reference (:func:`register_markers`)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import InputError, ReconstructionError
from ..io import grey
from ..markers import aruco_detector
from ..progress import ProgressFn
from ..types import CameraIntrinsics, Capture, RGBDFrame, apply
from .geometry import kabsch
from .options import MarkerOptions
from .results import KeyframeResult, RegistrationResult


@dataclass
class MarkerObservation:
    """One marker seen in one frame: its id, 2D corners (4, 2) in pixels, 3D corners (4, 3) in metres (NaN if unknown)."""

    marker_id: int
    corners_px: np.ndarray
    corners_m: np.ndarray
    side_m: float | None  # mean of the four sides measured in 3D


def _marker_plane_corners(
    frame: RGBDFrame, intr: CameraIntrinsics, corners: np.ndarray, inlier_m: float, region_scale: float = 1.0
) -> np.ndarray:
    """Lift 4 corners to 3D: intersect their rays with a robust surface fitted to the depth around the marker.

    The depth pixels of the marker's quad scaled by ``region_scale`` about its centre are fitted with a
    quadratic height field over their plane (the skin around a marker is smooth but curved), refitted
    twice without the points further than ``inlier_m`` / 3 MAD; each corner's ray is then intersected
    with it (Newton steps from the plane intersection).
    """
    import cv2

    H, W = frame.shape
    centre = corners.mean(axis=0)
    quad = centre + region_scale * (corners - centre)
    mask = np.zeros((H, W), np.uint8)
    cv2.fillConvexPoly(mask, np.round(quad).astype(np.int32), 1)
    mask = cv2.erode(mask, np.ones((3, 3), np.uint8))  # keep away from the region's edge
    v, u = np.nonzero(mask & (frame.depth_m > 0))
    nan = np.full((4, 3), np.nan)
    if len(u) < 20:
        return nan
    P = intr.backproject(u, v, frame.depth_m[v, u].astype(float))
    c = P.mean(axis=0)
    _, _, Vt = np.linalg.svd(P - c, full_matrices=False)
    e1, e2, n = Vt
    L = (P - c) @ np.stack([e1, e2, n]).T

    def basis(x, y):
        return np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=-1)

    keep = np.ones(len(P), bool)
    B = basis(L[:, 0], L[:, 1])
    coef = np.zeros(6)
    for _ in range(3):
        coef, *_ = np.linalg.lstsq(B[keep], L[keep, 2], rcond=None)
        dist = np.abs(L[:, 2] - B @ coef)
        scale = max(1.4826 * np.median(dist[keep]), 1e-4)
        keep = dist < min(inlier_m, 3 * scale)
        if keep.sum() < 20:
            return nan
    rays = np.stack([(corners[:, 0] - intr.cx) / intr.fx, (corners[:, 1] - intr.cy) / intr.fy, np.ones(4)], axis=1)
    R = np.stack([e1, e2, n])
    o = -c @ R.T  # the camera centre in local coordinates
    d = rays @ R.T
    if np.any(np.abs(d[:, 2]) < 1e-6):
        return nan
    s = (coef[0] - o[2]) / d[:, 2]  # plane z = coef[0] first, then Newton on z(s) - f(x(s), y(s))
    for _ in range(5):
        x, y, z = (o + s[:, None] * d).T
        f = basis(x, y) @ coef
        dfdx = coef[1] + 2 * coef[3] * x + coef[4] * y
        dfdy = coef[2] + coef[4] * x + 2 * coef[5] * y
        g = z - f
        dg = d[:, 2] - dfdx * d[:, 0] - dfdy * d[:, 1]
        s = s - g / np.where(np.abs(dg) < 1e-9, 1e-9, dg)
    return rays * s[:, None]


def detect_markers(
    frame: RGBDFrame, intr: CameraIntrinsics, options: MarkerOptions | None = None, detector=None
) -> dict[int, MarkerObservation]:
    """ArUco markers in one frame with their corners lifted to 3D, keyed by marker id.

    A marker seen twice in one frame is ambiguous and left out.
    """

    opts = options or MarkerOptions()
    det = detector or aruco_detector(opts.dictionary)
    gray = grey(frame.color)
    corners, ids, _ = det.detectMarkers(gray)
    out: dict[int, MarkerObservation] = {}
    if ids is None:
        return out
    ids = ids.reshape(-1)
    for c, mid in zip(corners, ids):
        mid = int(mid)
        if np.count_nonzero(ids == mid) > 1:
            continue
        c2 = c.reshape(4, 2).astype(float)
        c3 = _marker_plane_corners(frame, intr, c2, opts.plane_inlier_m, opts.depth_region_scale)
        side = None
        if np.all(np.isfinite(c3)):
            side = float(np.mean([np.linalg.norm(c3[k] - c3[(k + 1) % 4]) for k in range(4)]))
        out[mid] = MarkerObservation(mid, c2, c3, side)
    return out


def register_markers(
    capture: Capture,
    keyframes: Sequence[int],
    *,
    options: MarkerOptions | None = None,
    progress: ProgressFn | None = None,
) -> RegistrationResult:
    """Place ``keyframes`` (frame positions, the reference first) from ArUco marker corners."""
    opts = options or MarkerOptions()
    keyframes = list(keyframes)
    if not keyframes:
        raise InputError("register_markers: no keyframes given")
    t0 = time.perf_counter()
    det = aruco_detector(opts.dictionary)
    intr = capture.intrinsics
    obs = {}
    for n, pos in enumerate(keyframes):
        obs[pos] = detect_markers(capture.frames[pos], intr, opts, det)
        if progress:
            progress("detecting markers", (n + 1) / len(keyframes))
    ref = keyframes[0]
    ref_idx = capture.frames[ref].index
    if not obs[ref]:
        raise ReconstructionError(
            f"no {opts.dictionary} ArUco marker found in the reference frame {ref_idx}: "
            f"use --registration odometry or put the markers in view"
        )
    results: list[KeyframeResult] = []
    n_ref_corners = sum(int(np.isfinite(o.corners_m).all(axis=1).sum()) for o in obs[ref].values())
    for pos in keyframes:
        idx = capture.frames[pos].index
        sides = {m: o.side_m for m, o in obs[pos].items() if o.side_m is not None}
        kf = KeyframeResult(
            idx, np.eye(4) if pos == ref else np.full((4, 4), np.nan), method="markers", marker_sides_m=sides
        )
        for m, s in sides.items():
            if abs(s - opts.side_m) > opts.side_tolerance * opts.side_m:
                kf.warn(
                    f"marker {m} measures {1000 * s:.1f} mm in 3D, expected {1000 * opts.side_m:.1f} mm "
                    f"(off by more than {100 * opts.side_tolerance:.0f} %: bad depth or intrinsics)"
                )
        if pos == ref:
            kf.fitness, kf.rmse_m, kf.shared_corners = 1.0, 0.0, n_ref_corners
            results.append(kf)
            continue
        P, Q = [], []
        for m, o in obs[pos].items():
            r = obs[ref].get(m)
            if r is None:
                continue
            ok = np.isfinite(o.corners_m).all(axis=1) & np.isfinite(r.corners_m).all(axis=1)
            P.append(o.corners_m[ok])
            Q.append(r.corners_m[ok])
        P = np.concatenate(P) if P else np.zeros((0, 3))
        Q = np.concatenate(Q) if Q else np.zeros((0, 3))
        kf.shared_corners = len(P)
        shared_markers = sum(1 for m in obs[pos] if m in obs[ref])
        if len(P) >= opts.min_shared_corners and shared_markers < opts.min_shared_markers:
            kf.drop(
                f"only {shared_markers} marker shared with the reference (need {opts.min_shared_markers}: "
                f"one marker leaves the rotation poorly determined)"
            )
            results.append(kf)
            continue
        if len(P) < opts.min_shared_corners:
            seen = sorted(obs[pos]) or "none"
            kf.drop(
                f"only {len(P)} marker corner(s) shared with the reference (need {opts.min_shared_corners}; "
                f"markers seen here: {seen}, in the reference: {sorted(obs[ref])})"
            )
            results.append(kf)
            continue
        try:
            T = kabsch(P, Q)
        except InputError as exc:
            kf.drop(f"marker corners do not determine a pose ({exc})")
            results.append(kf)
            continue
        kf.T_reference_keyframe = T
        kf.rmse_m = float(np.sqrt(np.mean(np.sum((apply(T, P) - Q) ** 2, axis=1))))
        kf.fitness = len(P) / max(1, n_ref_corners)
        results.append(kf)
    return RegistrationResult(results, {"markers": time.perf_counter() - t0})
