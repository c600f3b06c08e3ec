"""The pose graph of keyframe pairs: its edges, the wound-region samples that judge them, consensus over
spanning trees, pruning and the least-squares placement of the keyframes."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..io import grey
from ..types import CameraIntrinsics, RGBDFrame, apply, invert_rigid
from .geometry import _max_displacement_m
from .options import OdometryOptions

log = logging.getLogger(__package__)  # the package's one logger, "woundview.registration"


@dataclass
class GraphEdge:
    """One keyframe-to-keyframe refinement of the pose graph (frame indices; ``T_target_source``)."""

    source: int
    target: int
    angle_deg: float  # between the two views, from the prediction
    init: str  # "tracking" or "graph": where the refinement started
    T_target_source: np.ndarray | None = None
    fitness: float = 0.0
    rmse_m: float = float("inf")
    shift_m: float = 0.0  # how far the refinement moved the wound region's points from the start
    rotation_deg: float = 0.0
    residual_m: float | None = None  # median |depth difference| over the wound region, after
    residual_init_m: float | None = None  # ... and at the start
    accepted: bool = False
    reason: str | None = None  # why not accepted / pruned
    graph_error_m: float | None = None  # after optimisation: max displacement of the region's points

    def to_dict(self) -> dict:
        return {
            "source": int(self.source),
            "target": int(self.target),
            "angle_deg": round(float(self.angle_deg), 3),
            "init": self.init,
            "fitness": float(self.fitness),
            "rmse_m": float(self.rmse_m),
            "shift_m": float(self.shift_m),
            "rotation_deg": float(self.rotation_deg),
            "residual_m": None if self.residual_m is None else float(self.residual_m),
            "residual_init_m": None if self.residual_init_m is None else float(self.residual_init_m),
            "accepted": bool(self.accepted),
            "reason": self.reason,
            "graph_error_m": None if self.graph_error_m is None else float(self.graph_error_m),
        }


class _Region:
    """A keyframe's wound region as sample points: camera-frame points, their grey values, and the frame's images."""

    def __init__(
        self,
        frame: RGBDFrame,
        intr: CameraIntrinsics,
        region: np.ndarray,
        max_points: int = 1500,
        depth_max_m: float = 3.0,
    ) -> None:

        self.frame = frame
        self.grey = grey(frame.color).astype(np.float32) / 255.0
        ok = region & (frame.depth_m > 0) & (frame.depth_m < depth_max_m)
        v, u = np.nonzero(ok)
        if len(u) > max_points:  # an even, deterministic thinning
            pick = np.linspace(0, len(u) - 1, max_points).round().astype(np.int64)
            v, u = v[pick], u[pick]
        self.points = intr.backproject(u, v, frame.depth_m[v, u].astype(float))
        self.values = self.grey[v, u]


def _region_residual(
    src: _Region, tgt: _Region, T_target_source: np.ndarray, intr: CameraIntrinsics, gate_m: float = 0.01
) -> tuple[float, float, float]:
    """Median |depth difference| (m), median |grey difference| and overlap of ``src``'s region seen from ``tgt``.

    The source's wound-region points are moved into the target camera and projected; the target's depth and
    grey value at that pixel are compared with the point's depth and grey value.  Points whose depth differs
    by more than ``gate_m`` (occluded, off the surface) count against the overlap, not the medians.
    """
    if not len(src.points):
        return float("inf"), float("inf"), 0.0
    q = apply(T_target_source, src.points)
    z = q[:, 2]
    front = z > 1e-6
    u = np.full(len(q), -1, np.int64)
    v = np.full(len(q), -1, np.int64)
    u[front] = np.round(intr.fx * q[front, 0] / z[front] + intr.cx).astype(np.int64)
    v[front] = np.round(intr.fy * q[front, 1] / z[front] + intr.cy).astype(np.int64)
    inside = front & (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
    d = np.zeros(len(q))
    d[inside] = tgt.frame.depth_m[v[inside], u[inside]]
    dz = np.abs(z - d)
    good = inside & (d > 0) & (dz < gate_m)
    if not good.any():
        return float("inf"), float("inf"), 0.0
    dI = np.abs(src.values[good] - tgt.grey[v[good], u[good]])
    return float(np.median(dz[good])), float(np.median(dI)), float(good.mean())


def _skew(v: np.ndarray) -> np.ndarray:
    """(N, 3) → (N, 3, 3) cross-product matrices."""
    z = np.zeros(len(v))
    return np.stack(
        [
            np.stack([z, -v[:, 2], v[:, 1]], -1),
            np.stack([v[:, 2], z, -v[:, 0]], -1),
            np.stack([-v[:, 1], v[:, 0], z], -1),
        ],
        1,
    )


def _exp_se3(xi: np.ndarray) -> np.ndarray:
    """exp of a twist (ω, v) as a 4×4 rigid transform (rotation by Rodrigues, translation to first order)."""
    w, v = xi[:3], xi[3:]
    th = float(np.linalg.norm(w))
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th < 1e-12:
        R = np.eye(3) + K
    else:
        R = np.eye(3) + math.sin(th) / th * K + (1 - math.cos(th)) / th**2 * K @ K
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, v
    return T


def _optimise(
    nodes: list[int],
    poses: dict[int, np.ndarray],
    edges: list[GraphEdge],
    ref: int,
    regions: dict,
    opts: OdometryOptions,
    points_per_edge: int = 100,
) -> dict[int, np.ndarray]:
    """Least squares over the pose graph, the reference fixed: ``T_reference_node`` of every node.

    Each pair's residual is the displacement of its source's wound-region points between the pair's
    transform and the one the node poses imply, ``inverse(X_t) X_s p − T_ts p``, so a pair weighs in where
    the wound is.  Levenberg–Marquardt (Gauss–Newton steps on right-multiplied twists, damped when a step does
    not lower the cost), in numpy: the same numbers on any thread count.  (Open3D's ``global_optimization``
    was tried first: its line process weighs an edge by its residual at the start, and from a start built on
    a wrong pair it pruned the right ones and kept the wrong one.)
    """
    free = [n for n in nodes if n != ref]
    col = {n: 6 * i for i, n in enumerate(free)}
    X = {n: np.asarray(poses[n], float).copy() for n in nodes}
    X[ref] = np.eye(4)
    pts = {}
    for e in edges:
        P = regions[e.source].points
        if len(P) > points_per_edge:
            P = P[np.linspace(0, len(P) - 1, points_per_edge).round().astype(np.int64)]
        pts[id(e)] = (P, apply(e.T_target_source, P))

    def residuals(X):
        return np.concatenate(
            [(apply(invert_rigid(X[e.target]) @ X[e.source], pts[id(e)][0]) - pts[id(e)][1]).ravel() for e in edges]
        )

    r = residuals(X)
    cost = float(r @ r)
    lam = 1e-6
    for _ in range(50):
        if not free:
            break
        rows = []
        for e in edges:
            P = pts[id(e)][0]
            A = invert_rigid(X[e.target]) @ X[e.source]
            q = apply(A, P)
            J = np.zeros((len(P), 3, 6 * len(free)))
            if e.source in col:
                c = col[e.source]
                J[:, :, c : c + 3] = -A[:3, :3] @ _skew(P)
                J[:, :, c + 3 : c + 6] = A[:3, :3]
            if e.target in col:
                c = col[e.target]
                J[:, :, c : c + 3] = _skew(q)
                J[:, :, c + 3 : c + 6] = -np.eye(3)
            rows.append(J.reshape(-1, 6 * len(free)))
        J = np.concatenate(rows)
        H, g = J.T @ J, J.T @ r
        while True:
            step = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), g)
            Xn = dict(X)
            for n in free:
                Xn[n] = X[n] @ _exp_se3(step[col[n] : col[n] + 6])
                U, _, Vt = np.linalg.svd(Xn[n][:3, :3])  # keep the rotation orthonormal
                Xn[n][:3, :3] = U @ Vt
            rn = residuals(Xn)
            cn = float(rn @ rn)
            if cn <= cost or lam > 1e6:
                break
            lam *= 10.0
        if cn > cost:
            break
        done = cost - cn <= 1e-15 + 1e-12 * cost or float(np.abs(step).max()) < 1e-12
        X, r, cost, lam = Xn, rn, cn, max(lam / 10.0, 1e-9)
        if done:
            break
    return X


def _components(nodes: Sequence[int], edges: Sequence[GraphEdge]) -> dict[int, int]:
    """Node → the smallest node of its connected component over ``edges``."""
    parent = {n: n for n in nodes}

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for e in edges:
        a, b = find(e.source), find(e.target)
        if a != b:
            parent[max(a, b)] = min(a, b)
    return {n: find(n) for n in nodes}


def _chain_poses(root: int, nodes: Sequence[int], edges: Sequence[GraphEdge]) -> dict[int, np.ndarray]:
    """``T_root_node`` composed along a breadth-first tree of ``edges`` (strongest edges first)."""
    adj: dict[int, list[tuple[int, np.ndarray, float]]] = {n: [] for n in nodes}
    for e in edges:
        adj[e.target].append((e.source, e.T_target_source, e.fitness))
        adj[e.source].append((e.target, invert_rigid(e.T_target_source), e.fitness))
    out = {root: np.eye(4)}
    queue = [root]
    while queue:
        a = queue.pop(0)
        for b, T_a_b, _ in sorted(adj[a], key=lambda t: (-t[2], t[0])):
            if b not in out:
                out[b] = out[a] @ T_a_b
                queue.append(b)
    return out


def _is_bridge(edge: GraphEdge, edges: Sequence[GraphEdge], nodes: Sequence[int]) -> bool:
    """True when ``edge`` lies on no cycle of ``edges`` (removing it disconnects its two keyframes)."""
    comp = _components(nodes, [e for e in edges if e is not edge])
    return comp[edge.source] != comp[edge.target]


def _consensus(
    kf_ids: list[int], ref: int, edges: list[GraphEdge], regions: dict, opts: OdometryOptions, max_trees: int = 5000
) -> list[GraphEdge]:
    """The largest set of pairs that agree with one placement of the keyframes; the others are marked pruned.

    Least squares spreads one wrong pair over its neighbours, and two wrong pairs that close a cycle of their
    own can outvote a right one, so the outliers are found first: every spanning tree of the pairs linked to
    the reference places the keyframes by composing its pairs, and the tree whose placement agrees with the
    most pairs (within ``consensus_error_m`` over their wound regions; ties: the smaller summed disagreement)
    wins.  Four keyframes have at most 16 trees; above ``max_trees`` candidate trees the pairs are taken
    greedily, most trusted (smallest shift from their prediction) first, each kept if it agrees.
    """
    from itertools import combinations

    comp = _components(kf_ids, edges)
    nodes = [n for n in kf_ids if comp[n] == comp[ref]]
    sub = [e for e in edges if comp[e.source] == comp[ref]]
    if len(nodes) < 3 or len(sub) < len(nodes):  # a tree or less: nothing to vote with
        return list(edges)

    def errors(X):
        return [
            _max_displacement_m(e.T_target_source, invert_rigid(X[e.target]) @ X[e.source], regions[e.source].points)
            for e in sub
        ]

    best_key, best_err = None, None
    k = len(nodes) - 1
    if math.comb(len(sub), k) <= max_trees:
        for tree in combinations(sub, k):
            c = _components(nodes, tree)
            if len(set(c.values())) != 1:
                continue
            err = errors(_chain_poses(ref, nodes, list(tree)))
            inl = [x <= opts.consensus_error_m for x in err]
            key = (sum(inl), -sum(x for x, i in zip(err, inl) if i))
            if best_key is None or key > best_key:
                best_key, best_err = key, err
    else:
        chosen: list[GraphEdge] = []
        for e in sorted(sub, key=lambda e: (e.shift_m, e.source, e.target)):
            trial = chosen + [e]
            c = _components(nodes, chosen)
            if c[e.source] == c[e.target]:
                X = _chain_poses(ref, nodes, chosen)
                if (
                    _max_displacement_m(
                        e.T_target_source, invert_rigid(X[e.target]) @ X[e.source], regions[e.source].points
                    )
                    > opts.consensus_error_m
                ):
                    continue
            chosen = trial
        comp_b = _components(nodes, chosen)
        linked = [n for n in nodes if comp_b[n] == comp_b[ref]]
        best_err = errors({**{n: np.eye(4) for n in nodes}, **_chain_poses(ref, linked, chosen)})
    keep = []
    for e, err in zip(sub, best_err):
        if err <= opts.consensus_error_m:
            keep.append(e)
        else:
            e.accepted = False
            e.graph_error_m = err
            e.reason = (
                f"disagrees with the other pairs by {1000 * err:.1f} mm over the wound region "
                f"(limit {1000 * opts.consensus_error_m:.1f} mm)"
            )
            log.info("pair %d -> %d voted out: %s", e.source, e.target, e.reason)
    return keep + [e for e in edges if e not in sub]


def _prune_and_optimise(
    kf_ids: list[int], ref: int, accepted: list[GraphEdge], regions: dict, opts: OdometryOptions
) -> tuple[dict[int, np.ndarray], dict[int, str]]:
    """``T_reference_keyframe`` of the keyframes the graph places, and why each other linked keyframe is not.

    Least squares over the pairs linked to the reference; while a pair disagrees with the optimised poses by
    more than ``graph_max_error_m`` (max over its wound region), the worst one is pruned and the graph solved
    again.  A pair on a cycle is checked by the others; a pair that is the only link to some keyframes (a
    bridge) is checked by nothing, so it is trusted only when the refinement stayed within
    ``max_bridge_shift`` of its depth and ``max_bridge_rotation_deg`` of the prediction it started from.
    """
    live = _consensus(kf_ids, ref, accepted, regions, opts)
    unplaced: dict[int, str] = {}
    while True:
        comp = _components(kf_ids, live)
        nodes = [n for n in kf_ids if comp[n] == comp[ref]]
        sub = [e for e in live if comp[e.source] == comp[ref]]
        if not sub:
            return {ref: np.eye(4)}, unplaced
        optimised = _optimise(nodes, _chain_poses(ref, nodes, sub), sub, ref, regions, opts)
        worst, worst_err = None, 0.0
        for e in sub:
            pred = invert_rigid(optimised[e.target]) @ optimised[e.source]
            e.graph_error_m = _max_displacement_m(e.T_target_source, pred, regions[e.source].points)
            if e.graph_error_m > worst_err:
                worst, worst_err = e, e.graph_error_m
        if worst is not None and worst_err > opts.graph_max_error_m:
            worst.accepted = False
            worst.reason = (
                f"disagrees with the other pairs by {1000 * worst_err:.2f} mm over the wound region "
                f"(limit {1000 * opts.graph_max_error_m:.2f} mm)"
            )
            log.info("pair %d -> %d pruned: %s", worst.source, worst.target, worst.reason)
            live.remove(worst)
            continue
        untrusted = []
        for e in sub:
            if not _is_bridge(e, sub, nodes):
                continue
            depth = float(np.median(regions[e.source].points[:, 2])) if len(regions[e.source].points) else 0.0
            limit = opts.max_bridge_shift * depth
            if e.shift_m > limit or e.rotation_deg > opts.max_bridge_rotation_deg:
                untrusted.append(e)
                e.accepted = False
                e.reason = (
                    f"the only link between its keyframes, and its refinement moved {1000 * e.shift_m:.1f} mm "
                    f"/ {e.rotation_deg:.1f}° from the {e.init} prediction (an unchecked link must stay "
                    f"within {1000 * limit:.1f} mm / {opts.max_bridge_rotation_deg:.1f}°)"
                )
        if not untrusted:
            return optimised, unplaced
        for e in untrusted:
            log.info("pair %d -> %d not trusted: %s", e.source, e.target, e.reason)
            live.remove(e)
