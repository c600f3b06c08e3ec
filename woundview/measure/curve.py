"""The perimeter curve: a closed loop resampled at even arc length, Savitzky–Golay smoothed (``mode="wrap"``,
the window a physical length), and a closed periodic cubic B-spline through it; its arc length by Gauss–Legendre
quadrature of |c'(u)| on every knot span."""

from __future__ import annotations

import numpy as np

from .config import MeasurementConfig

#: FITPACK's (knots, coefficients per coordinate, degree) of a B-spline curve
Tck = tuple[np.ndarray, list[np.ndarray], int]


def closed_arclength(p: np.ndarray) -> np.ndarray:
    seg = np.linalg.norm(np.diff(np.vstack([p, p[:1]]), axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample_closed(
    p: np.ndarray, spacing_m: float, *, min_points: int = 64, max_points: int = 4096
) -> tuple[np.ndarray, float]:
    """Resample a closed polyline at even arc-length steps → (points, actual spacing)."""
    s = closed_arclength(p)
    L = s[-1]
    n = int(np.clip(np.ceil(L / spacing_m), min_points, max_points))
    u = np.linspace(0.0, L, n, endpoint=False)
    q = np.vstack([p, p[:1]])
    out = np.stack([np.interp(u, s, q[:, i]) for i in range(3)], axis=1)
    return out, L / n


def periodic_spline(points: np.ndarray) -> Tck:
    """A closed periodic cubic B-spline interpolating ``points`` → FITPACK ``tck`` (parameter = chord length).

    ``splprep(per=1, s=0)``: 0.2 ms for 400 points, against 60 ms for ``make_interp_spline(bc_type="periodic")``.
    """
    from scipy.interpolate import splprep

    u = closed_arclength(points)
    keep = np.concatenate([[True], np.diff(u) > 1e-12])
    q = np.vstack([points, points[:1]])[keep]
    tck, _ = splprep(q.T, u=u[keep], per=1, s=0, k=3)
    return tck


def spline_eval(tck: Tck, u: np.ndarray, der: int = 0) -> np.ndarray:
    from scipy.interpolate import splev

    return np.stack(splev(u, tck, der=der), axis=-1)


def spline_length(tck: Tck, nodes: int = 5) -> float:
    """Arc length of a B-spline curve: Gauss–Legendre quadrature of |c'(u)| on every knot span."""
    t, k = tck[0], tck[2]
    knots = np.unique(t[k : len(t) - k])
    x, w = np.polynomial.legendre.leggauss(nodes)
    a, b = knots[:-1], knots[1:]
    mid, half = (a + b) / 2, (b - a) / 2
    u = (mid[:, None] + half[:, None] * x[None, :]).reshape(-1)
    speed = np.linalg.norm(spline_eval(tck, u, 1), axis=1).reshape(len(a), nodes)
    return float(np.sum(half * (speed @ w)))


def savgol_coefficients(window: int, polyorder: int) -> np.ndarray:
    """Savitzky–Golay smoothing weights: the centre value of the least-squares polynomial over the window.

    The same numbers as ``scipy.signal.savgol_coeffs(window, polyorder)`` (tested), without importing
    scipy.signal (1 s here, it pulls in scipy.stats).
    """
    half = window // 2
    x = np.arange(-half, half + 1, dtype=float)
    A = np.vander(x, polyorder + 1, increasing=True)
    return np.linalg.pinv(A)[0]


# kept over scipy.signal.savgol_filter(mode="wrap"): 1.9 vs 9.3 ms (+2.6 s import), 1.8e-14 relative off (not bit-identical)
def savgol_wrap(p: np.ndarray, window: int, polyorder: int) -> np.ndarray:
    """Savitzky–Golay smoothing of a closed sequence (rows), wrapping around its ends."""
    c = savgol_coefficients(window, polyorder)
    half = window // 2
    idx = (np.arange(len(p))[:, None] + np.arange(-half, half + 1)[None, :]) % len(p)
    return np.tensordot(p[idx], c, axes=([1], [0]))


def _binomial(p: np.ndarray, passes: int) -> np.ndarray:
    for _ in range(passes):
        p = 0.25 * np.roll(p, 1, axis=0) + 0.5 * p + 0.25 * np.roll(p, -1, axis=0)
    return p


def _presmooth(loop_m: np.ndarray, passes: int) -> np.ndarray:
    """The saw-tooth of the face rule off a closed vertex loop before it is resampled.

    ``passes`` binomial [1, 2, 1] / 4 filters over the loop's vertices (a zero at the alternating,
    vertex-to-vertex frequency of the saw-tooth), "twiced" (Tukey: B(p) + B(p − B(p))) so that a
    smooth curve is kept to 4th order: two plain passes shrank a 15 mm circle meshed at 0.8 mm by
    0.02 mm, twiced < 1 µm.  The resampling that follows is then at even arc length of a curve close
    to the true boundary, not of the saw-tooth (1.6–1.8× longer), so the smoothing window is a true length.
    """
    if passes <= 0 or len(loop_m) < 8:
        return loop_m
    b = _binomial(loop_m, passes)
    return b + _binomial(loop_m - b, passes)


def smooth_boundary(
    raw_m: np.ndarray, *, config: MeasurementConfig = MeasurementConfig()
) -> tuple[np.ndarray, Tck, int, float]:
    """Resample, Savitzky–Golay smooth (wrap) and spline a closed boundary → (smoothed, tck, window, spacing)."""
    smoothed, tck, win, spacing, _ = smooth_boundary_curves(raw_m, config)
    return smoothed, tck, win, spacing


def smooth_boundary_curves(
    raw_m: np.ndarray, config: MeasurementConfig
) -> tuple[np.ndarray, Tck, int, float, np.ndarray]:
    """:func:`smooth_boundary` and the twiced curve for the extents → (smoothed, tck, window, spacing, twiced)."""
    edge = np.linalg.norm(np.diff(np.vstack([raw_m, raw_m[:1]]), axis=0), axis=1)
    base = _presmooth(raw_m, config.presmooth_passes)
    p, spacing = resample_closed(base, config.resample_spacing_m)
    length = max(config.smoothing_length_m, config.smoothing_edges * float(np.median(edge)))
    win = int(round(length / spacing)) | 1
    win = max(win, config.smoothing_polyorder + 2 + (config.smoothing_polyorder % 2 == 0))
    if win >= len(p):
        win = len(p) - 1 if (len(p) - 1) % 2 else len(p) - 2
    twiced = p
    if win > config.smoothing_polyorder:
        s = savgol_wrap(p, win, config.smoothing_polyorder)
        if config.extent_twicing:
            # Tukey's twicing, S + S(I − S): the filter's own bias at a tip, S(p) − p, estimated on the
            # smoothed curve and put back — the same window, its bias of one order higher
            twiced = s + savgol_wrap(p - s, win, config.smoothing_polyorder)
        else:
            twiced = s
        p = s
    return p, periodic_spline(p), int(win), float(spacing), twiced
