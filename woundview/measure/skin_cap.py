"""The skin cap: the skin surface over the wound, a robust polynomial height field over the boundary's plane.

``z = f(x, y)`` (degree 2, or 4 where it halves the ring residual; Tukey-reweighted least squares on a MAD
scale), fitted to the mesh vertices in a ring just outside the boundary (``ring_gap_m`` … ``ring_gap_m +``
ring width).  Depth of a point = its distance to the cap along the cap's normal (the closest point on the
cap, by Gauss–Newton), positive below the skin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..planefit import fitted_plane
from ..types import Mesh
from .config import MeasurementConfig


def _monomials(degree: int) -> list[tuple[int, int]]:
    return [(i, d - i) for d in range(degree + 1) for i in range(d, -1, -1)]


def _powers(v: np.ndarray, n: int) -> list[np.ndarray]:
    """v⁰ … vⁿ by repeated products (an array's float power is a slow general pow)."""
    out = [np.ones_like(v)]
    for _ in range(n):
        out.append(out[-1] * v)
    return out


@dataclass
class SkinCap:
    """A polynomial height field ``z = f(x, y)`` in a local frame (origin, axes rows x, y, n).

    ``n`` points out of the skin (toward the reference camera).  Coordinates are scaled by
    ``scale_m`` inside the polynomial for conditioning.
    """

    origin_m: np.ndarray
    axes: np.ndarray  # (3, 3) rows: x (head), y, n (outward normal)
    coef: np.ndarray
    degree: int
    scale_m: float
    residual_rms_m: float  # robust RMS of the ring's residuals
    ring_points: int
    ring_coverage: float  # fraction of 24 angular sectors around the wound holding ring points
    ring_gap_m: float = 0.0  # the ring used starts this far outside the boundary
    rim_offset_m: float | None = None  # median of the band just outside the rim off the farther ring's cap
    curvature_quartic: bool = False  # a quadratic plus its curvature's own 4th-order term (see _quartic_terms)

    def to_local(self, p_m: np.ndarray) -> np.ndarray:
        return (np.asarray(p_m) - self.origin_m) @ self.axes.T

    def to_world(self, q: np.ndarray) -> np.ndarray:
        return np.asarray(q) @ self.axes + self.origin_m

    def _design(self, x, y, dx=0, dy=0):
        xs, ys = x / self.scale_m, y / self.scale_m
        px, py = _powers(xs, self.degree), _powers(ys, self.degree)
        cols = []
        for i, j in _monomials(self.degree):
            if i < dx or j < dy:
                cols.append(np.zeros_like(xs))
                continue
            c = 1.0
            for t in range(dx):
                c *= i - t
            for t in range(dy):
                c *= j - t
            cols.append(c * px[i - dx] * py[j - dy] / self.scale_m ** (dx + dy))
        return np.stack(cols, axis=-1)

    def _evaluate(self, x, y, gradient: bool):
        """f (and f_x, f_y) at (x, y) from shared powers: no design matrix (depth_below evaluates the cap
        ~20 times per call over every bed vertex; the matrix and its float powers were 0.3 s of a measure)."""
        xs, ys = np.asarray(x, float) / self.scale_m, np.asarray(y, float) / self.scale_m
        px, py = _powers(xs, self.degree), _powers(ys, self.degree)
        f = np.zeros_like(xs)
        fu, fv = (np.zeros_like(xs), np.zeros_like(xs)) if gradient else (None, None)
        for (i, j), c in zip(_monomials(self.degree), self.coef):
            if c == 0.0:
                continue
            f += c * (px[i] * py[j])
            if gradient and i:
                fu += (c * i) * (px[i - 1] * py[j])
            if gradient and j:
                fv += (c * j) * (px[i] * py[j - 1])
        if gradient:
            fu /= self.scale_m
            fv /= self.scale_m
        return f, fu, fv

    def height(self, x, y):
        return self._evaluate(x, y, False)[0]

    def gradient(self, x, y):
        _, fu, fv = self._evaluate(x, y, True)
        return fu, fv

    def depth_below(self, q: np.ndarray, iterations: int = 6) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance of local points (N, 3) to the cap along its normal (positive below the cap)
        and the foot points on the cap (N, 3), both in local coordinates."""
        x, y, z = q[:, 0].copy(), q[:, 1].copy(), q[:, 2]
        u, v = x.copy(), y.copy()
        for _ in range(iterations):  # Gauss–Newton for the closest point (u, v, f(u, v))
            f, fu, fv = self._evaluate(u, v, True)
            # residual r = (u − x, v − y, f − z), Jacobian columns (1, 0, f_u) and (0, 1, f_v): the normal
            # equations' 2 × 2 matrix [[1 + f_u², f_u f_v], [f_u f_v, 1 + f_v²]] has determinant
            # 1 + f_u² + f_v² ≥ 1, so its closed-form inverse is always safe (and 3× cheaper than a
            # batched solve)
            dz = f - z
            gu, gv = (u - x) + fu * dz, (v - y) + fv * dz  # Jᵀ r
            det = 1.0 + fu * fu + fv * fv
            u = u - ((1.0 + fv * fv) * gu - fu * fv * gv) / det
            v = v - ((1.0 + fu * fu) * gv - fu * fv * gu) / det
        f = self.height(u, v)
        d = np.sqrt((u - x) ** 2 + (v - y) ** 2 + (f - z) ** 2)
        return np.where(self.height(x, y) >= z, d, -d), np.stack([u, v, f], axis=1)


def head_frame(points: np.ndarray, head: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(origin, axes rows x, y, n, |head projected|) of the best plane through points: n toward the camera (the
    reference frame's origin), x the head direction projected on the plane (its principal axis where the head
    is nearly perpendicular to it)."""
    c, vt = fitted_plane(points, np.zeros(3))
    n = vt[2]
    hp = head - np.dot(head, n) * n
    norm = float(np.linalg.norm(hp))
    x = hp / norm if norm > 1e-6 else vt[0]
    y = np.cross(n, x)
    return c, np.stack([x, y, n]), norm


def fit_skin_cap(
    mesh: Mesh,
    bed_faces: np.ndarray,
    boundary_m: np.ndarray,
    head: np.ndarray,
    *,
    config: MeasurementConfig = MeasurementConfig(),
) -> tuple[SkinCap, float]:
    """Fit the skin cap to the ring of mesh vertices just outside the boundary → (cap, |head on plane|).

    The ring is ``ring_gap_m`` … ``ring_gap_m + width`` outside the boundary, unless the skin just
    outside the rim is out of line with the skin beyond it: the cap is first fitted
    ``rim_band_m`` further out, and when the band between (``ring_gap_m`` … ``ring_gap_m +
    rim_band_m``) sits more than ``rim_offset_limit_m`` off that cap (robust median) the farther
    ring is used: a reconstructed surface dips at the rim (rounded by the mesher) and overshoots a few
    millimetres out (the fit ringing across the step), which lifts a cap fitted from just outside; a raised
    (rolled, callused) wound edge is excluded the same way (docs/measurements.md, "Measurement parameters").
    """
    from scipy.spatial import cKDTree

    origin, axes, head_norm = head_frame(boundary_m, head)
    q_b = (boundary_m - origin) @ axes.T
    in_bed = np.zeros(mesh.n_vertices, bool)
    in_bed[mesh.faces[bed_faces].reshape(-1)] = True
    poly2 = q_b[:, :2]
    area2 = 0.5 * abs(np.dot(poly2[:, 0], np.roll(poly2[:, 1], -1)) - np.dot(poly2[:, 1], np.roll(poly2[:, 0], -1)))
    r_eq = float(np.sqrt(area2 / np.pi))
    width = max(config.ring_width_m, config.ring_width_fraction * r_eq)
    far_gap = config.ring_gap_m + config.rim_band_m
    reach = far_gap + width
    lo, hi = poly2.min(axis=0) - reach, poly2.max(axis=0) + reach
    q_all = (mesh.vertices_m - origin) @ axes.T
    near = np.flatnonzero(~in_bed & np.all((q_all[:, :2] >= lo) & (q_all[:, :2] <= hi), axis=1))
    q = q_all[near]
    dist, nearest = cKDTree(poly2).query(q[:, :2], distance_upper_bound=reach + 1e-9)
    ok = np.isfinite(dist) & (dist >= config.ring_gap_m)
    q, dist, nearest = q[ok], dist[ok], nearest[ok]
    # outside = on the outer side of the nearest boundary sample (the boundary is dense and smooth)
    tangent = np.roll(poly2, -1, axis=0) - np.roll(poly2, 1, axis=0)
    outward = np.stack([tangent[:, 1], -tangent[:, 0]], 1)
    if area2 > 0 and np.dot(poly2[:, 0], np.roll(poly2[:, 1], -1)) - np.dot(poly2[:, 1], np.roll(poly2[:, 0], -1)) < 0:
        outward = -outward  # clockwise loop
    outside = np.einsum("ij,ij->i", q[:, :2] - poly2[nearest], outward[nearest]) > 0
    q, dist = q[outside], dist[outside]
    scale = max(r_eq + reach, 1e-4)
    centre = q_b[:, :2].mean(axis=0)
    near_ring = q[dist <= config.ring_gap_m + width]
    cap = _fit_cap_ring(near_ring, origin, axes, scale, centre, config)
    cap.ring_gap_m, cap.rim_offset_m = config.ring_gap_m, None
    band = q[dist < far_gap]
    far_ring = q[dist >= far_gap]
    if config.rim_band_m > 0 and len(band) >= 20 and len(far_ring) >= 20:
        far = _fit_cap_ring(far_ring, origin, axes, scale, centre, config)
        if np.isfinite(far.residual_rms_m):
            off = float(np.median(band[:, 2] - far.height(band[:, 0], band[:, 1])))
            cap.rim_offset_m = off
            if abs(off) > config.rim_offset_limit_m and far.ring_coverage >= cap.ring_coverage - 1e-9:
                far.ring_gap_m, far.rim_offset_m = far_gap, off
                cap = far
    return cap, head_norm


def _fit_cap_ring(
    ring: np.ndarray, origin, axes, scale: float, centre: np.ndarray, config: MeasurementConfig
) -> SkinCap:
    """The robust polynomial height field through ring points (local coordinates)."""
    ang = np.arctan2(ring[:, 1] - centre[1], ring[:, 0] - centre[0])
    sectors = np.unique(np.floor((ang + np.pi) / (2 * np.pi) * 24).astype(int) % 24).size if len(ring) else 0
    coverage = sectors / 24.0
    max_degree = config.cap_degree
    if coverage < 0.9:
        max_degree = min(max_degree, 2)
    while max_degree > 0 and len(ring) < 3 * len(_monomials(max_degree)):
        max_degree -= 1
    best = SkinCap(origin, axes, np.zeros(1), 0, scale, np.inf, len(ring), coverage)
    if len(ring) == 0:
        return best
    # degree 2, then 4 only where it explains the ring much better (a strongly curved limb): on noisy
    # skin a higher degree gains little on the ring and swings across the hole (see cap_degree)
    # with config.curvature_quartic the quadratic carries its curvature's 4th-order term, and a free degree 4
    # must halve *its* residual (against the plain quadratic a free quartic wins on a curved limb and swings)
    for degree in sorted({min(2, max_degree), max_degree}):
        cap = _fit_cap_poly(
            ring, origin, axes, scale, coverage, degree, quartic=config.curvature_quartic and degree == 2
        )
        if not np.isfinite(best.residual_rms_m) or cap.residual_rms_m < config.cap_degree_gain * best.residual_rms_m:
            best = cap
    return best


def _fit_cap_poly(
    ring: np.ndarray, origin, axes, scale: float, coverage: float, degree: int, *, quartic: bool
) -> SkinCap:
    """Tukey-reweighted least squares of one polynomial degree (``quartic``: a quadratic plus its curvature's
    4th-order term, refitted together as a fixed point)."""
    cap = SkinCap(origin, axes, np.zeros(len(_monomials(degree))), degree, scale, np.inf, len(ring), coverage)
    A = cap._design(ring[:, 0], ring[:, 1])
    z4 = np.zeros(len(ring))
    w = np.ones(len(ring))
    coef = np.zeros(A.shape[1])
    for _ in range(8):  # Tukey biweight IRLS on a MAD scale
        Aw = A * w[:, None]
        coef = np.linalg.lstsq(Aw.T @ A, Aw.T @ (ring[:, 2] - z4), rcond=None)[0]
        if quartic:
            z4 = _curvature_quartic(coef, scale, ring[:, 0], ring[:, 1])
        r = ring[:, 2] - z4 - A @ coef
        sc = 1.4826 * np.median(np.abs(r - np.median(r))) + 1e-7
        c = 4.685 * sc
        w = np.where(np.abs(r) < c, (1 - (r / c) ** 2) ** 2, 0.0)
    r = ring[:, 2] - z4 - A @ coef
    inl = w > 0
    cap.coef = coef
    if quartic:  # as a degree-4 polynomial: the quadratic plus its curvature's 4th-order term
        cap = SkinCap(
            origin,
            axes,
            _with_curvature_quartic(coef, scale),
            4,
            scale,
            np.inf,
            len(ring),
            coverage,
            curvature_quartic=True,
        )
    cap.residual_rms_m = float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else float("inf")
    return cap


def _quartic_terms(coef2: np.ndarray, scale: float) -> np.ndarray:
    """Coefficients (scaled coordinates, monomials x⁴, x³y, x²y², xy³, y⁴) of the 4th-order term a surface of
    the quadratic's curvature has: (pᵀHp)(pᵀH²p)/8, H the quadratic's Hessian (p = (x, y) from the frame's
    origin).  Exact to 4th order for a cylinder or a sphere (z = −κs²/2 − κ³s⁴/8 along a principal direction
    s, κ = −h), which is what a limb, a heel or a torso is locally."""
    # degree-2 monomials in _monomials order: 1, x, y, x², xy, y² (scaled by ``scale``)
    a20, a11, a02 = coef2[3], coef2[4], coef2[5]
    H = np.array([[2 * a20, a11], [a11, 2 * a02]]) / scale**2
    H2 = H @ H
    A, B, C = H[0, 0], 2 * H[0, 1], H[1, 1]
    D, E, F = H2[0, 0], 2 * H2[0, 1], H2[1, 1]
    return np.array([A * D, A * E + B * D, A * F + B * E + C * D, B * F + C * E, C * F]) / 8.0 * scale**4


def _curvature_quartic(coef2: np.ndarray, scale: float, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    t = _quartic_terms(coef2, scale)
    px, py = _powers(x / scale, 4), _powers(y / scale, 4)
    return t[0] * px[4] + t[1] * px[3] * py[1] + t[2] * px[2] * py[2] + t[3] * px[1] * py[3] + t[4] * py[4]


def _with_curvature_quartic(coef2: np.ndarray, scale: float) -> np.ndarray:
    """The degree-4 coefficient vector (_monomials(4) order) of the quadratic plus its curvature's quartic."""
    out = np.zeros(len(_monomials(4)))
    out[:6] = coef2  # _monomials(4) starts with _monomials(2)'s order: 1, x, y, x², xy, y²
    m4 = _monomials(4)
    for (i, j), t in zip([(4, 0), (3, 1), (2, 2), (1, 3), (0, 4)], _quartic_terms(coef2, scale)):
        out[m4.index((i, j))] = t
    return out
