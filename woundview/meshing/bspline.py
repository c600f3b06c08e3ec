"""The default mesher: a tensor-product cubic B-spline height field over the points' principal plane (see
:mod:`woundview.meshing`), and the one-BLAS-thread context the small solves run in."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ReconstructionError
from ..types import Mesh
from .common import (
    MeshResult,
    colours_from_nearest,
    footprint,
    grid_faces,
    orient_towards,
    principal_frame,
)
from .options import BSplineOptions

# --------------------------------------------------------------------------- B-spline


@dataclass
class BSplineSurface:
    """A fitted height field h(u, v) over the plane through ``origin`` spanned by ``axes[0]``, ``axes[1]``.

    ``axes[2]`` is the plane normal, pointing towards the camera.  With a rim level
    (``rim_knots_u``/``rim_knots_v``/``rim_coefficients``) h is the base spline plus a finer one whose
    coefficients are zero away from the wound's rim (a two-level hierarchical B-spline).
    """

    origin: np.ndarray
    axes: np.ndarray  # (3, 3) rows e1, e2, e3
    knots_u: np.ndarray
    knots_v: np.ndarray
    coefficients: np.ndarray  # (n_u, n_v)
    weights: np.ndarray  # final robust weight per input point (0 = rejected)
    residual_rms_m: float
    info: dict = field(default_factory=dict)
    rim_knots_u: np.ndarray | None = None
    rim_knots_v: np.ndarray | None = None
    rim_coefficients: np.ndarray | None = None  # (m_u, m_v), zero off the rim

    def _levels(self):
        yield self.knots_u, self.knots_v, self.coefficients
        if self.rim_coefficients is not None:
            yield self.rim_knots_u, self.rim_knots_v, self.rim_coefficients

    def height(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """h at points (u, v) (same shape), clipped to the spline's domain."""
        u, v = np.asarray(u, float).ravel(), np.asarray(v, float).ravel()
        out = np.zeros(len(u))
        for tu, tv, c in self._levels():
            out += _rowwise_kron(_design(u, tu), _design(v, tv), c.shape[1]) @ c.ravel()
        return out

    def height_grid(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """h on the grid u (n,) × v (m,) → (n, m)."""
        out = np.zeros((len(u), len(v)))
        for tu, tv, c in self._levels():
            Bu = _design(np.asarray(u, float), tu)
            Bv = _design(np.asarray(v, float), tv)
            out += np.asarray(Bv @ np.asarray(Bu @ c).T).T
        return out

    def to_local(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, float) - self.origin) @ self.axes.T

    def to_world(self, local: np.ndarray) -> np.ndarray:
        return local @ self.axes + self.origin


def _knots(lo: float, hi: float, spacing: float) -> np.ndarray:
    m = max(1, int(math.ceil((hi - lo) / spacing)))
    step = (hi - lo) / m if hi > lo else spacing
    return lo + step * np.arange(-3, m + 4)


def _design(x: np.ndarray, t: np.ndarray):
    from scipy.interpolate import BSpline

    lo, hi = t[3], t[-4]
    x = np.clip(x, lo, hi - 1e-12 * max(1.0, abs(hi)))
    return BSpline.design_matrix(x, t, 3)


def _rowwise_kron(Bu, Bv, nv: int):
    """Rows of A = row-wise Kronecker product of two CSR design matrices (16 non-zeros a row)."""
    from scipy import sparse

    N = Bu.shape[0]
    Bu = Bu.tocsr()
    Bv = Bv.tocsr()
    Bu.sort_indices()
    Bv.sort_indices()
    if Bu.nnz != 4 * N or Bv.nnz != 4 * N:  # design_matrix gives k+1 entries a row; fall back if not
        Bu, Bv = Bu.toarray(), Bv.toarray()
        A = (Bu[:, :, None] * Bv[:, None, :]).reshape(N, -1)
        return sparse.csr_matrix(A)
    iu, bu = Bu.indices.reshape(N, 4), Bu.data.reshape(N, 4)
    iv, bv = Bv.indices.reshape(N, 4), Bv.data.reshape(N, 4)
    cols = (iu[:, :, None] * nv + iv[:, None, :]).reshape(N, 16)
    vals = (bu[:, :, None] * bv[:, None, :]).reshape(N, 16)
    indptr = np.arange(0, 16 * N + 1, 16)
    return sparse.csr_matrix((vals.ravel(), cols.ravel(), indptr), shape=(N, Bu.shape[1] * nv))


class _NormalEquations:
    """``AᵀWA`` of a tensor-product B-spline design matrix as a band, summed per knot cell.

    Every row of ``A`` (from :func:`_rowwise_kron`) holds 16 entries on the same 16 columns as every other
    row whose point lies in the same knot cell, so the 136 products of a row's upper triangle are summed per
    cell first (``np.add.reduceat`` over the points sorted by cell) and only then scattered into the banded
    storage of :func:`scipy.linalg.solveh_banded`.  Measured on pis4 (46 k points, 51 × 51 control points):
    24 ms a round against 81 ms for the sparse product ``A.T @ A.multiply(w)``, the same matrix to 2e-15
    relative (the sums run in another order).  :attr:`ok` is False when ``A`` is not of that form (the dense
    fallback of :func:`_rowwise_kron`); the caller then takes the sparse product.
    """

    def __init__(self, A, bandwidth: int) -> None:
        A = A.tocsr()
        N, n = A.shape
        self.n, self.bw = n, int(bandwidth)
        self.ok = A.nnz == 16 * N and N > 0
        if not self.ok:
            return
        cols = A.indices.reshape(N, 16).astype(np.int64)
        vals = A.data.reshape(N, 16)
        self.order = np.argsort(cols[:, 0], kind="stable")
        cs = cols[self.order]
        first = cs[:, 0]
        self.starts = np.flatnonzero(np.r_[True, first[1:] != first[:-1]])
        cell = np.repeat(np.arange(len(self.starts)), np.diff(np.r_[self.starts, N]))
        head = cs[self.starts]
        ia, ib = np.triu_indices(16)
        # every row of a cell on its cell's 16 columns, ascending, within the band: else the sparse product
        if not (
            np.array_equal(cs, head[cell])
            and np.all(np.diff(head, axis=1) > 0)
            and np.all(head[:, ib] - head[:, ia] <= self.bw)
        ):
            self.ok = False
            return
        self.vals = vals[self.order]
        self.ia, self.ib = ia, ib
        self.flat = ((self.bw + head[:, ia] - head[:, ib]) * n + head[:, ib]).ravel()
        # the rows in blocks of whole cells, ≈ 1500 rows (≈ 1.6 MB of products) each: one (N, 136) array is 50 MB
        # on pis4, which numpy asks the kernel to back with huge pages — faulting those in cost more system time
        # (0.1 → 0.3 s) than the whole product
        self.blocks = []
        lo = 0
        while lo < len(self.starts):
            hi = int(np.searchsorted(self.starts, self.starts[lo] + 1500, side="right"))
            hi = max(hi, lo + 1)
            self.blocks.append((lo, hi))
            lo = hi
        self.N = N

    def band(self, w: np.ndarray) -> np.ndarray:
        """The upper band (bandwidth + 1, n) of ``AᵀWA``, W = diag(w)."""
        ws = np.asarray(w, float)[self.order]
        S = np.empty((len(self.starts), len(self.ia)))
        bounds = np.r_[self.starts, self.N]
        for lo, hi in self.blocks:
            r0, r1 = bounds[lo], bounds[hi]
            V = self.vals[r0:r1]
            S[lo:hi] = np.add.reduceat(
                V[:, self.ia] * (V[:, self.ib] * ws[r0:r1, None]), self.starts[lo:hi] - r0, axis=0
            )
        return np.bincount(self.flat, weights=S.ravel(), minlength=(self.bw + 1) * self.n).reshape(self.bw + 1, self.n)


def _add_band(ab: np.ndarray, M) -> np.ndarray:
    """``ab`` (upper band storage) plus the upper triangle of the symmetric sparse ``M``."""
    C = M.tocoo()
    up = C.row <= C.col
    bw = ab.shape[0] - 1
    np.add.at(ab, (bw + C.row[up] - C.col[up], C.col[up]), C.data[up])
    return ab


def _solve_band(ab: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve with a symmetric positive definite matrix in upper band storage (see :func:`_solve_spd_banded`)."""
    from scipy.linalg import solveh_banded

    with _one_blas_thread():
        return solveh_banded(ab, np.asarray(b, float).ravel(), check_finite=False)


def _second_difference(n: int):
    from scipy import sparse

    if n < 3:
        return sparse.csr_matrix((0, n))
    return sparse.diags([1.0, -2.0, 1.0], [0, 1, 2], shape=(n - 2, n), format="csr")


def _solve_spd_banded(M, b: np.ndarray, bandwidth: int) -> np.ndarray:
    """Solve M x = b for a symmetric positive definite sparse M with the given bandwidth.

    The normal matrix of a tensor-product spline is banded (control points ordered u-major, v-minor:
    bandwidth 3·n_v + 3); a banded Cholesky costs n·b² against SuperLU's general sparse LU
    (measured: ≈ 5× faster on 40×40 control points).
    """
    from scipy.linalg import solveh_banded

    C = M.tocoo()
    up = C.row <= C.col
    n = M.shape[0]
    ab = np.zeros((bandwidth + 1, n))
    ab[bandwidth + C.row[up] - C.col[up], C.col[up]] = C.data[up]
    with _one_blas_thread():
        return solveh_banded(ab, np.asarray(b, float).ravel(), check_finite=False)


def _one_blas_thread():
    """A context in which BLAS runs on one thread (a no-op without threadpoolctl).

    The banded Cholesky is small (n ≈ 2600, bandwidth ≈ 160 on pis4): OpenBLAS's threads only spin against
    each other and against other processes on a loaded machine (measured on pis4, load ≈ 6 on 2 cores:
    five solves 4.2 s → 0.45 s wall; the whole B-spline mesher 2.15 → 0.92 s CPU).
    """
    controller = _blas_controller()
    if controller is None:  # pragma: no cover - threadpoolctl is a dependency; without it the solve is only slower
        import contextlib

        return contextlib.nullcontext()
    return controller.limit(limits=1, user_api="blas")


@functools.cache
def _blas_controller():
    """threadpoolctl's view of the loaded BLAS libraries, made once: ``threadpool_limits`` scans every loaded
    library at each call (14 ms CPU a call, 8 calls a B-spline fit, loaded).  The first call comes after
    ``scipy.linalg`` is imported, so scipy's and numpy's OpenBLAS are both in it."""
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:  # pragma: no cover
        return None
    import scipy.linalg  # noqa: F401 — scipy's own OpenBLAS, loaded before the controller looks

    return ThreadpoolController()


def one_blas_thread():
    """BLAS (numpy's and scipy's OpenBLAS) on one thread inside; the previous limits are restored after.

    ``measure`` and ``reconstruct`` run inside it: their matrices are small (the pose graph's 1800×18
    Jacobian, the B-spline's banded systems, the measurement's fits), and on 2 cores OpenBLAS's second
    thread only spins — measured on the 40-frame pis4 phantom, the pose graph 0.26 → 0.07 s CPU (loaded).
    The numbers are those of ``OMP_NUM_THREADS=1`` (tests/test_measure_determinism.py checks 1 and 2 threads
    give the same bits).
    """
    return _one_blas_thread()


def _greville(t: np.ndarray) -> np.ndarray:
    """The abscissae of a cubic B-spline's control points (where each one acts most)."""
    return (t[1:-3] + t[2:-2] + t[3:-1]) / 3.0


def _fit_level(
    u,
    v,
    h,
    tu,
    tv,
    *,
    smoothness: float,
    rounds: int,
    opts: BSplineOptions,
    spacing: float,
    w0: np.ndarray | None = None,
    g0: np.ndarray | None = None,
    adapt: bool = True,
):
    """One penalised, Tukey-reweighted least-squares fit on the knots (tu, tv).

    ``g0`` (n_u, n_v): a fixed relative penalty per control point (1 = the base ``smoothness``);
    ``adapt``: after each round the penalty is also scaled by the crease measure of this fit
    (``opts.edge_scale_m``).  Returns (coefficients (n_u·n_v,), robust weights, residuals, g map, crease map).
    """
    from scipy import ndimage, sparse

    nu, nv = len(tu) - 4, len(tv) - 4
    N = len(h)
    A = _rowwise_kron(_design(u, tu), _design(v, tv), nv)
    Du, Dv = _second_difference(nu), _second_difference(nv)
    Iu, Iv = sparse.identity(nu, format="csr"), sparse.identity(nv, format="csr")
    R = sparse.kron(Du, Iv)
    S = sparse.kron(Iu, Dv)
    # the smoothness weight is relative to the data per control point, so it does not change with density
    lam = smoothness * N / (nu * nv)
    ridge = sparse.identity(nu * nv, format="csr") * (1e-9 * N / (nu * nv))
    base = np.ones((nu, nv)) if g0 is None else np.asarray(g0, float)

    def penalty(g):
        gR, gS = g[1:-1, :].ravel(), g[:, 1:-1].ravel()
        return (lam * (R.T @ R.multiply(gR[:, None]) + S.T @ S.multiply(gS[:, None])) + ridge).tocsr()

    w = np.ones(N) if w0 is None else np.asarray(w0, float).copy()
    g = base
    fixed = penalty(g)
    mag = np.zeros((nu, nv))
    coef = np.zeros(nu * nv)
    bandwidth = 3 * nv + 3
    normal = _NormalEquations(A, bandwidth)
    AT = A.T.tocsr() if normal.ok else None
    for it in range(rounds + 1):
        if normal.ok:
            coef = _solve_band(_add_band(normal.band(w), fixed), AT @ (w * h))
        else:
            Aw = A.multiply(w[:, None]).tocsr()
            coef = _solve_spd_banded(A.T @ Aw + fixed, Aw.T @ h, bandwidth=bandwidth)
        r = h - A @ coef
        # the control grid's second differences are the penalty operators' own rows (R: along u, S: along v)
        duu = np.zeros((nu, nv))
        dvv = np.zeros((nu, nv))
        duu[1:-1] = (R @ coef).reshape(-1, nv)
        dvv[:, 1:-1] = (S @ coef).reshape(nu, -1)
        mag = ndimage.gaussian_filter(np.hypot(duu, dvv), opts.edge_blur_cells, mode="nearest")
        lap = ndimage.gaussian_filter(duu + dvv, opts.edge_blur_cells, mode="nearest")
        if it == rounds:
            break
        if adapt and opts.edge_scale_m:
            edge = opts.edge_scale_m * (spacing / opts.knot_spacing_m) ** 2  # the same curvature on coarser knots
            g = base / (1.0 + (mag / edge) ** 2)
            fixed = penalty(g)
        inl = w > 0
        scale = max(1.4826 * float(np.median(np.abs(r[inl] - np.median(r[inl])))), 1e-5)
        z = r / (opts.tukey_c * scale)
        w = np.where(np.abs(z) < 1, (1 - z**2) ** 2, 0.0)
    return coef, w, r, g, (mag, lap)


def fit_bspline_height_field(
    points: np.ndarray, *, options: BSplineOptions | None = None, camera_m: np.ndarray | None = None
) -> BSplineSurface:
    """Fit a robust penalised cubic B-spline height field to points (N, 3) (metres).

    With ``options.rim_knot_spacing_m`` a rim level follows (see :class:`BSplineOptions`): a finer
    spline fitted to the base fit's residual on the control points where the base fit found a crease
    (the wound's rim), zero elsewhere — the wall can turn as sharply as the fine knots allow while the
    noise elsewhere stays smoothed by the base level.
    """
    opts = options or BSplineOptions()
    P = np.asarray(points, float)
    cam = np.zeros(3) if camera_m is None else np.asarray(camera_m, float)
    origin, axes = principal_frame(P, cam)
    L = (P - origin) @ axes.T
    if np.ptp(L[:, 1]) > np.ptp(L[:, 0]):  # make v the shorter axis: the normal matrix's bandwidth is 3·n_v + 3
        axes = np.stack([axes[1], -axes[0], axes[2]])
        L = (P - origin) @ axes.T
    u, v, h = L[:, 0], L[:, 1], L[:, 2]
    extent = float(max(np.ptp(u), np.ptp(v)))
    spacing = max(opts.knot_spacing_m, extent / opts.max_control_per_axis)
    tu = _knots(u.min(), u.max(), spacing)
    tv = _knots(v.min(), v.max(), spacing)
    coef, w, r, g, mag = _fit_level(
        u, v, h, tu, tv, smoothness=opts.smoothness, rounds=opts.robust_iterations, opts=opts, spacing=spacing
    )
    info: dict = {}
    rim_level = None
    if opts.rim_knot_spacing_m and opts.rim_knot_spacing_m < spacing:
        rim_level = _fit_rim_level(u, v, h, r, w, tu, tv, mag, spacing, extent, opts)
    if rim_level is not None:
        fu, fv, cf, w, r, info = rim_level
    inl = w > 0
    rms = float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else float("nan")
    surf = BSplineSurface(origin, axes, tu, tv, coef.reshape(len(tu) - 4, len(tv) - 4), w, rms, info)
    if rim_level is not None:
        surf.rim_knots_u, surf.rim_knots_v, surf.rim_coefficients = fu, fv, cf
    return surf


def _fit_rim_level(u, v, h, r, w, tu, tv, mag, spacing, extent, opts: BSplineOptions):
    """The rim level: a finer B-spline fitted to the base fit's residual on the control points at the rim only.

    The rim is where the base fit's crease measure (``mag``, its blurred control-grid second
    differences) exceeds what noise and skin curvature give (``opts.rim_crease_m``).  There the fine
    level's penalty is relaxed by up to ``1 + rim_relax``; its control points elsewhere are zero, and
    the penalty rows that reach them taper the correction to zero at the band's edge.  Only the
    active control points are unknowns (a few thousand), so it costs little beside the base fit.
    Returns (knots u, knots v, coefficients (m_u, m_v), weights, residuals, info) or None.
    """
    from scipy import ndimage, sparse
    from scipy.interpolate import RegularGridInterpolator

    fs = max(opts.rim_knot_spacing_m, extent / opts.max_rim_control_per_axis)
    if fs >= spacing:
        return None
    mag, lap = mag
    lo, hi = (c * (spacing / opts.knot_spacing_m) ** 2 for c in opts.rim_crease_m)
    rim = np.clip((mag - lo) / (hi - lo), 0.0, 1.0)
    if opts.rim_convex_dilation is not None:
        # only the crease at the wall's top (convex: the skin turning down) and a few base cells around it:
        # relaxed at the wall's foot as well, the rim level fitted the floor's noise there and the deepest
        # vertex read 0.2–0.35 mm deep (leg4, arm8, flat5); with 3 cells ≈ 0.1 mm (docs/reconstruction.md)
        convex = lap < 0
        if opts.rim_convex_dilation > 0:
            convex = ndimage.binary_dilation(convex, iterations=int(opts.rim_convex_dilation))
        rim = rim * convex
    if not (rim > 0).any():
        return None
    fu, fv = _knots(u.min(), u.max(), fs), _knots(v.min(), v.max(), fs)
    mu, mv = len(fu) - 4, len(fv) - 4
    interp = RegularGridInterpolator((_greville(tu), _greville(tv)), rim, bounds_error=False, fill_value=None)
    UU, VV = np.meshgrid(_greville(fu), _greville(fv), indexing="ij")
    rim_f = np.clip(interp(np.stack([UU.ravel(), VV.ravel()], 1)).reshape(mu, mv), 0.0, 1.0)
    # unknowns: the rim's control points and two more around them (room to taper to zero)
    active = ndimage.binary_dilation(rim_f > 0.02, iterations=2)
    act = np.flatnonzero(active.ravel())
    if len(act) == 0:
        return None
    A = _rowwise_kron(_design(u, fu), _design(v, fv), mv).tocsc()[:, act].tocsr()
    rows = np.flatnonzero(np.diff(A.indptr) > 0)  # points on the rim band
    A = A[rows]
    g = 1.0 / (1.0 + opts.rim_relax * rim_f**2)
    N = len(h)
    lam = opts.rim_smoothness * N / (mu * mv)
    R = sparse.kron(_second_difference(mu), sparse.identity(mv, format="csr")).tocsr()
    S = sparse.kron(sparse.identity(mu, format="csr"), _second_difference(mv)).tocsr()
    ops = ((R, g[1:-1, :].ravel()), (S, g[:, 1:-1].ravel()))
    pen = 0
    for D, gg in ops:
        Da = D.tocsc()[:, act].tocsr()
        keep = np.diff(Da.indptr) > 0
        Da = Da[keep]
        pen = pen + Da.T @ Da.multiply(gg[keep][:, None])
    fixed = (lam * pen + sparse.identity(len(act)) * (1e-9 * N / (mu * mv))).tocsr()
    hr = r[rows]  # the base fit's residual: what the rim level has to explain
    # fresh weights on the band: the base fit's rounded wall rejected some of the wall's own points
    wr = np.ones(len(rows))
    for it in range(opts.rim_robust_iterations + 1):
        Aw = A.multiply(wr[:, None]).tocsr()
        M = ((A.T @ Aw) + fixed).tocoo()
        # the active points keep their u-major order, so the compressed matrix is still banded (narrowly:
        # only a ring of control points per row) and the banded Cholesky applies
        x = _solve_spd_banded(M, Aw.T @ hr, bandwidth=int(np.abs(M.row - M.col).max()))
        rr = hr - A @ x
        if it == opts.rim_robust_iterations:
            break
        inl = wr > 0
        scale = max(1.4826 * float(np.median(np.abs(rr[inl] - np.median(rr[inl])))), 1e-5)
        z = rr / (opts.tukey_c * scale)
        wr = np.where(np.abs(z) < 1, (1 - z**2) ** 2, 0.0)
    cf = np.zeros(mu * mv)
    cf[act] = x
    w_out, r_out = w.copy(), r.copy()
    w_out[rows], r_out[rows] = wr, rr
    info = {"rim_knot_spacing_m": float(fs), "rim_control_points": int(len(act)), "rim_points": int(len(rows))}
    return fu, fv, cf.reshape(mu, mv), w_out, r_out, info


def mesh_bspline(P, C, camera_m, opts: BSplineOptions) -> MeshResult:
    surf = fit_bspline_height_field(P, options=opts, camera_m=camera_m)
    L = surf.to_local(P)
    inl = surf.weights > 0
    extent = float(max(np.ptp(L[inl, 0]), np.ptp(L[inl, 1])))
    cell = max(opts.footprint_cell_m, extent / (opts.max_grid_per_axis / 2))
    s = max(opts.mesh_spacing_m, extent / opts.max_grid_per_axis)
    occ, u0, v0 = footprint(L[inl, 0], L[inl, 1], cell)
    gu = np.arange(u0, u0 + occ.shape[0] * cell + 1e-12, s)
    gv = np.arange(v0, v0 + occ.shape[1] * cell + 1e-12, s)
    cu = np.minimum(((gu - u0) / cell).astype(int), occ.shape[0] - 1)
    cv = np.minimum(((gv - v0) / cell).astype(int), occ.shape[1] - 1)
    inside = occ[cu[:, None], cv[None, :]]
    H = surf.height_grid(gu, gv)
    ids, faces = grid_faces(inside)
    UU, VV = np.meshgrid(gu, gv, indexing="ij")
    local = np.stack([UU[inside], VV[inside], H[inside]], axis=1)
    if len(faces) == 0:
        raise ReconstructionError("B-spline meshing: the data footprint is empty")
    n_wall = 0
    if opts.wall_edge_factor:
        local, faces, n_wall = _refine_steep_cells(ids, gu, gv, H, local, faces, surf, s, opts.wall_edge_factor)
    V = surf.to_world(local)
    faces = orient_towards(V, faces, camera_m)
    mesh = Mesh(V, faces, colours_from_nearest(V, P[inl], C[inl]))
    info = {
        "control_points": list(surf.coefficients.shape),
        "inlier_fraction": float(inl.mean()),
        "knot_spacing_m": float(surf.knots_u[1] - surf.knots_u[0]),
        "wall_cells_refined": int(n_wall),
        **surf.info,
    }
    return MeshResult(mesh, "bspline", surf.residual_rms_m, info)


def _refine_steep_cells(ids, gu, gv, H, local, faces, surf: BSplineSurface, s: float, factor: float):
    """Split the grid's steep cells so that a wall has vertices down its height, not only at its top and foot.

    A grid edge longer than ``factor`` × the spacing (a wall steeper than acos(1/factor)) gets
    intermediate vertices on the spline every spacing of its length; each cell with such an edge is
    re-triangulated as a fan from a vertex at its centre (on the spline), which stays conforming with
    its neighbours whatever their edges' counts.  Without this a near-vertical wall one cell wide is
    two long triangles: the label transfer's face rule then gives half the wall to the skin (measured on a
    6 mm vertical-rim bed: 4 % of the bed's area lost in the outer 0.5 mm).
    Returns (local vertices, faces, number of cells refined).
    """
    nu, nv = H.shape
    n0 = len(local)
    new_pts: list[np.ndarray] = []
    count = [n0]

    def edge_points(i0, j0, i1, j1, n):
        t = (np.arange(1, n + 1) / (n + 1))[:, None]
        uv = (1 - t) * np.array([gu[i0], gv[j0]]) + t * np.array([gu[i1], gv[j1]])
        h = surf.height(uv[:, 0], uv[:, 1])
        idx = np.arange(count[0], count[0] + n)
        count[0] += n
        new_pts.append(np.c_[uv, h])
        return idx

    def n_split(dh):
        L = np.hypot(s, dh)
        return np.where(L > factor * s, np.ceil(L / s).astype(int) - 1, 0)

    both_u = (ids[:-1, :] >= 0) & (ids[1:, :] >= 0)
    both_v = (ids[:, :-1] >= 0) & (ids[:, 1:] >= 0)
    nsu = np.where(both_u, n_split(np.diff(H, axis=0)), 0)  # edge (i, j)-(i+1, j)
    nsv = np.where(both_v, n_split(np.diff(H, axis=1)), 0)  # edge (i, j)-(i, j+1)
    quad = (ids[:-1, :-1] >= 0) & (ids[1:, :-1] >= 0) & (ids[1:, 1:] >= 0) & (ids[:-1, 1:] >= 0)
    steep = quad & ((nsu[:, :-1] > 0) | (nsu[:, 1:] > 0) | (nsv[:-1, :] > 0) | (nsv[1:, :] > 0))
    if not steep.any():
        return local, faces, 0
    eu: dict = {}
    ev: dict = {}
    for i, j in zip(*np.nonzero(nsu)):
        eu[i, j] = edge_points(i, j, i + 1, j, int(nsu[i, j]))
    for i, j in zip(*np.nonzero(nsv)):
        ev[i, j] = edge_points(i, j, i, j + 1, int(nsv[i, j]))
    si, sj = np.nonzero(steep)
    cuv = np.c_[0.5 * (gu[si] + gu[si + 1]), 0.5 * (gv[sj] + gv[sj + 1])]
    c_idx = np.arange(count[0], count[0] + len(si))
    count[0] += len(si)
    new_pts.append(np.c_[cuv, surf.height(cuv[:, 0], cuv[:, 1])])
    empty = np.zeros(0, np.int64)
    fan = []
    for k, (i, j) in enumerate(zip(si, sj)):
        a, b, c, d = ids[i, j], ids[i + 1, j], ids[i + 1, j + 1], ids[i, j + 1]
        loop = np.concatenate(
            [
                [a],
                eu.get((i, j), empty),
                [b],
                ev.get((i + 1, j), empty),
                [c],
                eu.get((i, j + 1), empty)[::-1],
                [d],
                ev.get((i, j), empty)[::-1],
            ]
        )
        nxt = np.roll(loop, -1)
        fan.append(np.stack([np.full(len(loop), c_idx[k]), loop, nxt], axis=1))
    # the grid's two triangles per quad, in grid_faces' order: drop those of the refined quads
    qid = -np.ones(quad.shape, np.int64)
    qid[quad] = np.arange(int(quad.sum()))
    drop = np.zeros(len(faces), bool)
    nq = int(quad.sum())
    drop[qid[steep]] = True
    drop[nq + qid[steep]] = True
    faces = np.concatenate([faces[~drop], np.concatenate(fan)])
    local = np.concatenate([local] + new_pts)
    used = np.zeros(len(local), bool)  # a split edge on the footprint's border with no whole cell beside it
    used[faces.ravel()] = True
    if not used.all():
        remap = np.cumsum(used) - 1
        local, faces = local[used], remap[faces]
    return local, faces, int(len(si))
