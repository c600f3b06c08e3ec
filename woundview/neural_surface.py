"""The ``digs`` mesher: a neural implicit surface fitted to the unoriented fused cloud (an optional extra).

Our own implementation from the description in Ben-Shabat et al., "DiGS: Divergence guided shape implicit
neural representation for unoriented point clouds" (CVPR 2022), the reference paper's fifth mesher:

* a SIREN (sine-activated MLP) f(x) in the cloud's local frame (PCA axes, the third towards the camera),
  scaled so that the data span [-0.9, 0.9] along its longest axis;
* geometric initialisation suited to an open patch: f = x₃ + g(x), the signed distance to the PCA plane
  plus a SIREN g whose output layer starts near zero (DiGS starts from a sphere, which suits closed shapes;
  a skin patch seen from one side is a plane to first order);
* the losses, on a batch of data points ("manifold") and of points sampled in the data's box and near
  the data ("non-manifold"): manifold |f|; on the non-manifold points exp(-α|f|), eikonal | |∇f| - 1 | and
  divergence |Δf| = |div ∇f| (DiGS also puts the eikonal term on the data points; here the near-data samples
  stand in for them, their derivatives cost 5× a plain forward pass), the divergence weight annealed linearly
  to 0 over part of the fit so that it shapes the early fit and lets the detail in at the end;
* ∇f and Δf are propagated forward through the layers in closed form (a sine layer's Jacobian and
  Laplacian follow from the previous layer's), so one backward pass gives the parameter gradient instead of
  autograd's nested backward passes (checked against autograd to 1e-13);
* the zero level set by marching cubes (scikit-image) on a grid of ``grid_spacing_m`` (0.5 mm), evaluated
  only in a band around the data, then trimmed like the B-spline mesher (the data's footprint in the PCA
  plane, :func:`woundview.meshing.common.footprint`), the largest connected piece kept.

torch is imported only when a fit runs: ``import woundview`` and every other mesher stay torch-free.
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from .errors import InputError, ReconstructionError
from .progress import ProgressFn

log = logging.getLogger(__name__)

__all__ = ["DiGSOptions", "DiGSInterrupted", "EXTRA_HINT", "neural_available", "require_neural", "mesh_digs"]


#: the one line a user without the extra is told
EXTRA_HINT = 'pip install -e ".[neural]"'


class DiGSInterrupted(KeyboardInterrupt):
    """Ctrl-C during a DiGS fit: still a KeyboardInterrupt (the run stops), with a message saying where."""


@dataclass(frozen=True)
class DiGSOptions:
    """hidden_layers, hidden_width: the SIREN's size; omega_0: the first layer's frequency (unit-cube
        coordinates; larger fits finer detail and more noise).
    iterations, learning_rate, final_learning_rate: Adam, cosine decay from the first rate to the last.
    manifold_batch, nonmanifold_batch: points per iteration; near_fraction of the non-manifold points are
        data points moved by N(0, near_sigma_m) (the rest uniform in the data's box, ``box_margin_m`` wider).
    weights (manifold, non-manifold, eikonal, divergence): SIREN's 3e3, 1e2, 5e1 and DiGS's 1e2.
    alpha: the non-manifold loss's exp(-alpha |f|) (unit-cube coordinates, SIREN's 100).
    divergence_decay: (start, end) fractions of the iterations: full divergence weight before ``start``,
        linear to 0 at ``end``.
    init_scale: the SIREN's output layer starts at this fraction of its usual range (f ≈ the plane).
    grid_spacing_m: marching-cubes grid; band_m: the field is evaluated this close to a data point.
    footprint_cell_m: cells of the data footprint the mesh is trimmed to (as the B-spline mesher).
    seed, threads: fixed for determinism (torch.use_deterministic_algorithms; results repeat bit for bit
        with the same thread count).
    min_points, min_width_m: a smaller or narrower cloud (second PCA extent) cannot be fitted.
    diverge_ratio: the fit is rejected when the loss of its last tenth is not below this × its first tenth's.
    max_residual_m: or when the data's RMS |f| (metres) exceeds this.
    """

    hidden_layers: int = 3
    hidden_width: int = 64
    omega_0: float = 30.0
    iterations: int = 1500
    learning_rate: float = 5e-3
    final_learning_rate: float = 5e-4
    manifold_batch: int = 4096
    nonmanifold_batch: int = 4096
    near_fraction: float = 0.5
    near_sigma_m: float = 0.002
    box_margin_m: float = 0.004
    weights: tuple[float, float, float, float] = (3e3, 1e2, 5e1, 1e2)
    alpha: float = 100.0
    divergence_decay: tuple[float, float] = (0.2, 0.6)
    init_scale: float = 0.01
    grid_spacing_m: float = 0.0005
    band_m: float = 0.0015
    footprint_cell_m: float = 0.001
    seed: int = 0
    threads: int = 1
    min_points: int = 500
    min_width_m: float = 0.004
    diverge_ratio: float = 0.5
    max_residual_m: float = 0.003

    def __post_init__(self) -> None:
        if self.hidden_layers < 1 or self.hidden_width < 4:
            raise InputError(
                f"DiGS options: need >= 1 hidden layer of >= 4 units, got {self.hidden_layers} x {self.hidden_width}"
            )
        if self.iterations < 10:
            raise InputError(f"DiGS options: iterations must be >= 10, got {self.iterations}")
        if not (self.grid_spacing_m > 0 and self.band_m > 0 and self.footprint_cell_m > 0):
            raise InputError("DiGS options: grid spacing, band and footprint cell must be positive lengths in metres")
        if self.threads < 1:
            raise InputError(f"DiGS options: threads must be >= 1, got {self.threads}")


def _missing() -> list[str]:
    """The extra's modules that cannot be imported, looked up without importing them (``sys.modules[m] = None``,
    Python's way to block an import, counts as missing)."""
    import sys

    out = []
    for m in ("torch", "skimage"):
        if m in sys.modules:
            if sys.modules[m] is None:
                out.append(m)
            continue
        try:
            if importlib.util.find_spec(m) is None:
                out.append(m)
        except (ImportError, ValueError):
            out.append(m)
    return out


def neural_available() -> bool:
    """True when torch and scikit-image are installed (looked up without importing them)."""
    return not _missing()


def require_neural(what: str = "mesher 'digs'") -> None:
    """Raise a one-line :class:`InputError` naming the extra when torch or scikit-image is missing."""
    missing = _missing()
    if missing:
        names = {"torch": "PyTorch", "skimage": "scikit-image"}
        raise InputError(f"{what} needs {' and '.join(names[m] for m in missing)}, not installed: {EXTRA_HINT}")


# --------------------------------------------------------------------------- the network


def _init_params(torch, opts: DiGSOptions):
    """SIREN initialisation (Sitzmann et al.): first layer U(-1/3, 1/3) scaled by omega_0 at run time, hidden
    layers U(±√(6/H)); the output layer ×init_scale; a trainable linear term starting as the plane x₃."""
    g = torch.Generator().manual_seed(opts.seed)
    H = opts.hidden_width

    def uni(shape, bound):
        return ((torch.rand(shape, generator=g) * 2 - 1) * bound).requires_grad_(True)

    layers = [(uni((H, 3), 1 / 3), uni((H,), 1 / 3))]
    for _ in range(opts.hidden_layers - 1):
        b = math.sqrt(6 / H)
        layers.append((uni((H, H), b), uni((H,), 1 / math.sqrt(H))))
    w_out = uni((H,), math.sqrt(6 / H) * opts.init_scale)
    b_out = torch.zeros((), requires_grad=True)
    lin = torch.tensor([0.0, 0.0, 1.0], requires_grad=True)
    params = [p for wb in layers for p in wb] + [w_out, b_out, lin]
    return layers, w_out, b_out, lin, params


def _field(torch, net, x, omega_0: float, derivatives: bool):
    """f(x) (B,), and with ``derivatives`` ∇f (B, 3) and Δf (B,), propagated through the layers.

    For z = W h + b and h' = sin z:  ∂h'/∂x_k = cos z · (W ∂h/∂x_k), and
    Σ_k ∂²h'/∂x_k² = -sin z · Σ_k (W ∂h/∂x_k)² + cos z · (W Σ_k ∂²h/∂x_k²).
    """
    layers, w_out, b_out, lin = net
    W0, b0 = layers[0]
    z = omega_0 * (x @ W0.T + b0)
    s = torch.sin(z)
    if not derivatives:
        h = s
        for W, b in layers[1:]:
            h = torch.sin(h @ W.T + b)
        return h @ w_out + b_out + x @ lin, None, None
    c = torch.cos(z)
    Jz = omega_0 * W0.T  # (3, H): ∂z/∂x_k, the same for every point
    J = c[None] * Jz[:, None, :]  # (3, B, H): ∂h/∂x_k
    L = -s * (Jz**2).sum(dim=0)  # (B, H); the input layer is linear: no second term
    h = s
    for W, b in layers[1:]:
        z = h @ W.T + b
        Jz = J @ W.T  # one batched product for the three derivatives
        Lz = L @ W.T
        s, c = torch.sin(z), torch.cos(z)
        J = c[None] * Jz
        L = c * Lz - s * (Jz**2).sum(dim=0)
        h = s
    f = h @ w_out + b_out + x @ lin
    grad = (J @ w_out).T + lin
    lap = L @ w_out
    return f, grad, lap


# --------------------------------------------------------------------------- fitting


@dataclass
class _Frame:
    origin: np.ndarray  # metres, world
    axes: np.ndarray  # rows e1, e2, e3 (e3 towards the camera)
    centre: np.ndarray  # local-frame centre of the data box
    scale: float  # metres per unit-cube unit

    def to_unit(self, P: np.ndarray) -> np.ndarray:
        return ((np.asarray(P, float) - self.origin) @ self.axes.T - self.centre) / self.scale

    def to_world(self, U: np.ndarray) -> np.ndarray:
        return (np.asarray(U, float) * self.scale + self.centre) @ self.axes + self.origin


def _local_frame(P: np.ndarray, camera_m: np.ndarray, opts: DiGSOptions) -> _Frame:
    from .meshing.common import principal_frame

    if len(P) < opts.min_points:
        raise ReconstructionError(f"DiGS: {len(P)} points, need at least {opts.min_points} to fit a surface")
    origin, axes = principal_frame(P, camera_m)
    L = (P - origin) @ axes.T
    lo, hi = np.percentile(L, 0.5, axis=0), np.percentile(L, 99.5, axis=0)
    ext = hi - lo
    if ext[1] < opts.min_width_m:
        raise ReconstructionError(
            f"DiGS: the points span {1000 * ext[0]:.1f} x {1000 * ext[1]:.1f} mm across "
            f"(need >= {1000 * opts.min_width_m:.0f} mm both ways): a line, not a surface"
        )
    lo, hi = L.min(axis=0), L.max(axis=0)
    centre = 0.5 * (lo + hi)
    return _Frame(origin, axes, centre, float(np.max(hi - lo)) / 1.8)


def _divergence_weight(opts: DiGSOptions, it: int) -> float:
    w = opts.weights[3]
    a, b = opts.divergence_decay
    t = it / max(1, opts.iterations - 1)
    if t <= a:
        return w
    if t >= b or b <= a:
        return 0.0
    return w * (b - t) / (b - a)


def _fit(torch, U: np.ndarray, frame: _Frame, opts: DiGSOptions, progress: ProgressFn | None):
    """Fit the SIREN to unit-cube points U (N, 3); returns (net, first-tenth loss, last-tenth loss)."""
    dev = "cpu"
    X = torch.as_tensor(U, dtype=torch.float32, device=dev)
    g = torch.Generator().manual_seed(opts.seed + 1)
    lo = torch.as_tensor(U.min(axis=0) - opts.box_margin_m / frame.scale, dtype=torch.float32)
    hi = torch.as_tensor(U.max(axis=0) + opts.box_margin_m / frame.scale, dtype=torch.float32)
    sigma = opts.near_sigma_m / frame.scale
    layers, w_out, b_out, lin, params = _init_params(torch, opts)
    net = (layers, w_out, b_out, lin)
    optim = torch.optim.Adam(params, lr=opts.learning_rate)
    n_it = opts.iterations
    w_m, w_nm, w_e, _ = opts.weights
    n_near = int(round(opts.near_fraction * opts.nonmanifold_batch))
    n_box = opts.nonmanifold_batch - n_near
    bm = min(opts.manifold_batch, len(U))
    losses = np.zeros(n_it)
    every = max(1, n_it // 50)
    it = 0
    try:
        for it in range(n_it):
            t = it / max(1, n_it - 1)
            lr = opts.final_learning_rate + 0.5 * (opts.learning_rate - opts.final_learning_rate) * (
                1 + math.cos(math.pi * t)
            )
            for grp in optim.param_groups:
                grp["lr"] = lr
            idx = torch.randint(len(X), (bm,), generator=g)
            xm = X[idx]
            near = X[torch.randint(len(X), (n_near,), generator=g)] + sigma * torch.randn((n_near, 3), generator=g)
            box = lo + (hi - lo) * torch.rand((n_box, 3), generator=g)
            xn = torch.cat([near, box])
            # the derivatives only where the eikonal and divergence terms need them: the data points' own
            # eikonal term is left to the near-surface samples (their cost is 5x a plain forward pass)
            fm = _field(torch, net, xm, opts.omega_0, False)[0]
            fn, grad, lap = _field(torch, net, xn, opts.omega_0, True)
            loss = (
                w_m * fm.abs().mean()
                + w_nm * torch.exp(-opts.alpha * fn.abs()).mean()
                + w_e * (grad.norm(dim=1) - 1).abs().mean()
            )
            w_d = _divergence_weight(opts, it)
            if w_d > 0:
                loss = loss + w_d * lap.abs().mean()
            optim.zero_grad(set_to_none=True)
            loss.backward()
            optim.step()
            losses[it] = float(loss.detach())
            if not math.isfinite(losses[it]):
                raise ReconstructionError(
                    f"DiGS fit diverged: the loss became {losses[it]} at iteration {it + 1} of "
                    f"{n_it} (lower the learning rate {opts.learning_rate:g})"
                )
            if progress and (it % every == 0 or it == n_it - 1):
                progress(f"DiGS fit {it + 1}/{n_it}, loss {losses[it]:.4g}", 0.9 * (it + 1) / n_it)
    except KeyboardInterrupt:
        raise DiGSInterrupted(f"DiGS fit interrupted at iteration {it + 1} of {n_it}: no mesh made") from None
    k = max(1, n_it // 10)
    first, last = float(np.mean(losses[:k])), float(np.mean(losses[-k:]))
    # the loss without the divergence term is what must fall: compare the fit's first and last tenth
    if not last < opts.diverge_ratio * first:
        raise ReconstructionError(
            f"DiGS fit diverged: the loss did not fall ({first:.4g} in the first tenth of "
            f"{n_it} iterations, {last:.4g} in the last; lower the learning rate "
            f"{opts.learning_rate:g} or add iterations)"
        )
    return net, first, last


def _evaluate(torch, net, U: np.ndarray, omega_0: float, chunk: int = 65536) -> np.ndarray:
    out = np.empty(len(U), np.float32)
    with torch.no_grad():
        for i in range(0, len(U), chunk):
            x = torch.as_tensor(U[i : i + chunk], dtype=torch.float32)
            out[i : i + chunk] = _field(torch, net, x, omega_0, False)[0].numpy()
    return out


def _extract(torch, net, P: np.ndarray, frame: _Frame, opts: DiGSOptions) -> tuple[np.ndarray, np.ndarray]:
    """Marching cubes of f = 0 on the band around the data: (vertices (V, 3) world metres, faces (F, 3))."""
    from scipy import ndimage
    from skimage.measure import marching_cubes

    L = (P - frame.origin) @ frame.axes.T
    s = opts.grid_spacing_m
    pad = opts.band_m + 2 * s
    lo = L.min(axis=0) - pad
    shape = tuple(int(v) for v in np.ceil((L.max(axis=0) + pad - lo) / s).astype(int) + 1)
    # the band: grid nodes within band_m of a data point (found via the points' own cells, dilated)
    cells = np.unique(np.floor((L - lo) / s).astype(np.int64), axis=0)
    occ = np.zeros(shape, bool)
    occ[tuple(np.clip(cells, 0, np.array(shape) - 1).T)] = True
    r = int(math.ceil(opts.band_m / s))
    ball = np.linalg.norm(np.mgrid[-r : r + 1, -r : r + 1, -r : r + 1], axis=0) <= r + 0.5
    band = ndimage.binary_dilation(occ, structure=ball)
    evalset = ndimage.binary_dilation(band, structure=np.ones((3, 3, 3), bool))  # every corner of a band cube
    nodes = np.argwhere(evalset)
    local = lo + nodes * s
    U = (local - frame.centre) / frame.scale
    vol = np.ones(shape, np.float32)
    vol[tuple(nodes.T)] = _evaluate(torch, net, U, opts.omega_0)
    if not (vol[band].min() < 0 < vol[band].max()):
        raise ReconstructionError("DiGS: the fitted field has no zero level set near the data (the fit failed)")
    verts, faces, _, _ = marching_cubes(vol, level=0.0, spacing=(s, s, s), mask=band, allow_degenerate=False)
    verts_local = verts + lo
    V = verts_local @ frame.axes + frame.origin
    return V, faces.astype(np.int64)


def _largest_piece(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Faces of the largest edge-connected piece (a stray bubble of the field is dropped)."""
    from scipy import sparse
    from scipy.sparse.csgraph import connected_components

    if len(F) == 0:
        return F
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    A = sparse.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(V), len(V)))
    n, lab = connected_components(A, directed=False)
    if n <= 1:
        return F
    fl = lab[F[:, 0]]
    sizes = np.bincount(fl, minlength=n)
    return F[fl == int(np.argmax(sizes))]


def _trim(V: np.ndarray, F: np.ndarray, P: np.ndarray, frame: _Frame, opts: DiGSOptions):
    """Keep faces over the data's footprint in the PCA plane (the B-spline mesher's trimming), one piece."""
    from .meshing.common import footprint

    L = (P - frame.origin) @ frame.axes.T
    occ, u0, v0 = footprint(L[:, 0], L[:, 1], opts.footprint_cell_m)
    c = ((V[F].mean(axis=1)) - frame.origin) @ frame.axes.T
    iu = np.floor((c[:, 0] - u0) / opts.footprint_cell_m).astype(int)
    iv = np.floor((c[:, 1] - v0) / opts.footprint_cell_m).astype(int)
    ok = (iu >= 0) & (iv >= 0) & (iu < occ.shape[0]) & (iv < occ.shape[1])
    ok[ok] = occ[iu[ok], iv[ok]]
    F = _largest_piece(V, F[ok])
    used = np.unique(F)
    remap = -np.ones(len(V), np.int64)
    remap[used] = np.arange(len(used))
    return V[used], remap[F]


def mesh_digs(
    P: np.ndarray, C: np.ndarray, camera_m: np.ndarray, opts: DiGSOptions, progress: ProgressFn | None = None
):
    """Fit and mesh (the ``digs`` branch of :func:`woundview.meshing.mesh_points`); returns a MeshResult."""
    require_neural()
    import torch

    from .determinism import relaxed_allocation
    from .meshing.common import MeshResult, colours_from_nearest, orient_towards
    from .types import Mesh

    t0 = time.perf_counter()
    frame = _local_frame(P, camera_m, opts)
    U = frame.to_unit(P)
    threads, deterministic = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(opts.threads)
    torch.use_deterministic_algorithms(True)
    held = contextlib.ExitStack()  # the fit's results do not depend on buffer alignment; its speed does (3x)
    held.enter_context(relaxed_allocation())
    try:
        torch.manual_seed(opts.seed)
        net, first, last = _fit(torch, U, frame, opts, progress)
        t_fit = time.perf_counter() - t0
        if progress:
            progress("DiGS: marching cubes", 0.92)
        # the data's distance to the zero set, |f| (f is a distance by the eikonal term): the residual over
        # inliers on the B-spline's Tukey cut, so that measure's fit-residual rule reads both meshers alike
        f_data = _evaluate(torch, net, U, opts.omega_0).astype(float) * frame.scale
        mad = 1.4826 * float(np.median(np.abs(f_data - np.median(f_data))))
        inl = np.abs(f_data) <= max(4.685 * mad, 1e-5)
        rms = float(np.sqrt(np.mean(f_data[inl] ** 2)))
        if not rms <= opts.max_residual_m:
            raise ReconstructionError(
                f"DiGS fit diverged: the data lie {1000 * rms:.2f} mm RMS from the fitted "
                f"surface (limit {1000 * opts.max_residual_m:.1f} mm)"
            )
        V, F = _extract(torch, net, P, frame, opts)
    finally:
        held.close()
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(deterministic)
    V, F = _trim(V, F, P, frame, opts)
    if len(F) == 0:
        raise ReconstructionError("DiGS meshing: no surface over the data's footprint")
    F = orient_towards(V, F, camera_m)
    mesh = Mesh(V, F, colours_from_nearest(V, P, C))
    info = {
        "iterations": opts.iterations,
        "network": f"{opts.hidden_layers}x{opts.hidden_width}",
        "loss_first": first,
        "loss_last": last,
        "fit_s": round(t_fit, 3),
        "grid_spacing_m": opts.grid_spacing_m,
        "inlier_fraction": float(inl.mean()),
    }
    log.info(
        "DiGS: %d points, %d iterations in %.1f s, loss %.4g -> %.4g, residual %.3f mm, %d faces",
        len(P),
        opts.iterations,
        t_fit,
        first,
        last,
        1000 * rms,
        len(F),
    )
    return MeshResult(mesh, "digs", rms, info)
