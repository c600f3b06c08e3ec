"""2D → 3D label transfer: wound masks of the keyframes onto the reconstructed mesh.

The reference method (Harkämper et al., section "Mesh Segmentation via 2D-to-3D
Label Transfer"): every keyframe's depth image is lifted into a point cloud in
the reference camera frame, each point labelled wound / not wound by that
keyframe's mask; every mesh vertex takes the majority label of its K nearest
neighbours (Euclidean) in the pooled clouds of all keyframes; faces take the
label of the majority of their three vertices.

Implementation choices (measured on the analytic meshes in
``tests/test_measure_transfer.py``):

* One k-d tree per keyframe, queried for K neighbours each; the pooled K
  nearest neighbours are the K smallest distances of the union of the
  per-keyframe lists.  This is *exactly* the pooled K-NN, and it lets any subset
  of keyframes be re-voted without a new query: :meth:`TransferVotes.labels`
  is how the leave-one-keyframe-out uncertainty re-transfers in milliseconds.
* Neighbours farther than ``max_distance_m`` do not vote when a vertex has any
  nearer neighbour (a vertex far from every point still gets the vote of its K
  nearest, and counts as *not covered*: see ``TransferDiagnostics.coverage``).
* A keyframe whose wound touches the image border (within
  ``border_margin_px``) sees only part of the wound: its points vote with
  ``border_weight`` (default 0.5) instead of 1 and it is flagged.
* Face rule ``"majority"`` (≥ 2 of 3 vertices wound).  Its area bias: the
  labelled region's edge runs through the faces that straddle the true
  boundary, so the bias is a fraction of one edge length times the perimeter,
  of either sign, and shrinks with mesh resolution.  The alternatives bound it:
  ``"all"`` (3 of 3) never covers more than a convex wound (its faces lie in
  the hull of the inside vertices: an underestimate, provably), ``"any"`` (1 of 3)
  covers it but for slivers where a face straddles the edge with no vertex
  inside (an overestimate in practice).
  ``docs/measurements.md`` gives the figures.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from .errors import InputError
from .types import CameraIntrinsics, Mesh, WoundLabels

log = logging.getLogger(__name__)

FaceRule = Literal["majority", "all", "any"]


@dataclass(frozen=True)
class TransferConfig:
    """Parameters of the label transfer.

    k: neighbours per vertex (the reference method's K).
    max_distance_m: neighbours farther than this do not vote (unless a vertex has none nearer).
    pixel_stride: lift every n-th pixel in both directions (2 → a quarter of the pixels).  Only the
        window that sees the wound is lifted, so 1 costs little (+24 ms CPU on pis4) and read closer
        on the phantoms (area pis4 −2.4 → −1.8 %, sd −13.7 → −11.2 %; flat perimeter +1.7 → +0.9 %),
        but on the 1.5 mm analytic grid of tests/test_measure_transfer.py the leave-one-keyframe-out
        spread then no longer grows with a keyframe whose mask is 12 mm off (1.7 vs 7.9 mm² for
        consistent masks): kept at 2 until the jackknife is looked at again.
    border_margin_px: a wound pixel this close to the image edge means the wound is cut by the border.
    border_weight: vote weight of a keyframe whose wound is cut by the border (1 = no penalty).
    face_rule: "majority" (≥ 2 of 3 vertices), "all" (3 of 3) or "any" (≥ 1 of 3).
    crop_margin_m: points farther than this outside the voting region (and the mesh's box) are not lifted.
    roi_margin_m: mesh vertices farther than this outside the box of all keyframes' wound points do
        not vote (they are not wound); at least ``max_distance_m``.
    projection: a second vote, from the masks at each vertex's pixel in the keyframes that see it
        (not seen: outside the image, no depth there, or more than ``visibility_tolerance_m`` behind
        the depth read there), averaged over the mesh's 1-ring ``projection_smoothing`` times.
        ``"max"``: a vertex's wound fraction is the larger of the K-NN and the projection votes;
        ``"replace"``: the projection vote wherever some keyframe sees the vertex; ``"off"``: K-NN only
        (the reference method).  Why: on a wall that meets the skin steeply the K-NN neighbours of a wall
        vertex are mostly the dense skin points at the rim (the wall itself has few depth readings), so the
        wall's upper part was labelled skin: a 6 mm vertical-rim bed lost 4.1 % of its area within 0.5 mm
        of the outline (docs/reconstruction.md).  Measured with ground-truth masks (area error, off → max):
        leg4 −5.2 → −0.9 %, sd −7.3 → −2.8 %, flat5 −4.8 → −1.6 %, pis4 +0.7 → +1.7 %, flat +0.6 → +1.4 %.
    projection_twicing: the smoothed projection vote is twiced (S + S(I − S), the same 1-ring passes): an
        average cut at 0.5 moves inwards where the outline is convex, so the plain one ate a thin wound's
        tips (a 16 × 4 mm ellipse, 0.5 mm pixels and edges: length −0.6 mm beyond the unsmoothed vote's,
        twiced −0.2 mm; tests/test_transfer_tips.py; docs/measurements.md "Session 5: label transfer").
    """

    k: int = 9
    max_distance_m: float = 0.004
    pixel_stride: int = 2
    border_margin_px: int = 2
    border_weight: float = 0.5
    face_rule: FaceRule = "majority"
    crop_margin_m: float = 0.01
    roi_margin_m: float = 0.01
    projection: Literal["off", "max", "replace"] = "max"
    visibility_tolerance_m: float = 0.003
    projection_smoothing: int = 2
    projection_twicing: bool = True

    def __post_init__(self) -> None:
        if self.k < 1:
            raise InputError(f"transfer k: expected >= 1, got {self.k}")
        if self.pixel_stride < 1:
            raise InputError(f"transfer pixel_stride: expected >= 1, got {self.pixel_stride}")
        if not 0 < self.border_weight <= 1:
            raise InputError(f"transfer border_weight: expected in (0, 1], got {self.border_weight}")
        if self.face_rule not in ("majority", "all", "any"):
            raise InputError(f"transfer face_rule: expected majority, all or any, got {self.face_rule!r}")
        if self.max_distance_m <= 0:
            raise InputError(f"transfer max_distance_m: expected > 0, got {self.max_distance_m}")
        if self.roi_margin_m < self.max_distance_m:
            raise InputError(
                f"transfer roi_margin_m: expected >= max_distance_m ({self.max_distance_m}), got {self.roi_margin_m}"
            )


@dataclass
class KeyframeView:
    """What the transfer needs of one keyframe: its depth, its mask and its pose in the reference frame."""

    index: int
    depth_m: np.ndarray  # float32 H×W, 0 = no reading
    mask: np.ndarray  # bool H×W
    T_reference_keyframe: np.ndarray  # 4×4
    name: str = ""

    def __post_init__(self) -> None:
        if self.depth_m.ndim != 2 or self.mask.shape != self.depth_m.shape:
            raise InputError(
                f"keyframe {self.index}: mask {self.mask.shape} and depth {self.depth_m.shape} must be the same H×W"
            )
        if self.mask.dtype != bool:
            raise InputError(f"keyframe {self.index}: mask must be bool, got {self.mask.dtype}")
        T = np.asarray(self.T_reference_keyframe, float)
        if T.shape != (4, 4):
            raise InputError(f"keyframe {self.index}: pose must be 4x4, got {T.shape}")
        self.T_reference_keyframe = T


def wound_touches_border(mask: np.ndarray, margin_px: int = 2) -> bool:
    """True when any wound pixel lies within ``margin_px`` of the image edge."""
    m = max(int(margin_px), 1)
    return bool(mask[:m].any() or mask[-m:].any() or mask[:, :m].any() or mask[:, -m:].any())


@dataclass
class KeyframeDiagnostics:
    index: int
    points: int  # lifted points (after stride and crop)
    wound_points: int
    border_cut: bool
    weight: float
    covered_vertices: int  # voting vertices (near the wound) with one of this keyframe's points within max_distance_m
    agreement_iou: float | None  # IoU of this keyframe's own labels with the consensus, on the vertices it covers

    def to_dict(self) -> dict:
        return {
            "index": self.index,
            "points": self.points,
            "wound_points": self.wound_points,
            "border_cut": self.border_cut,
            "weight": self.weight,
            "covered_vertices": self.covered_vertices,
            "agreement_iou": None if self.agreement_iou is None else round(float(self.agreement_iou), 4),
        }


@dataclass
class TransferDiagnostics:
    keyframes: list[KeyframeDiagnostics]
    coverage: float  # fraction of wound vertices with a point of some keyframe within max_distance_m
    mean_vote_margin: float  # mean |vote - 0.5| * 2 over wound vertices (1 = unanimous)

    @property
    def border_cut(self) -> list[int]:
        return [d.index for d in self.keyframes if d.border_cut]

    @property
    def min_agreement(self) -> float | None:
        vals = [d.agreement_iou for d in self.keyframes if d.agreement_iou is not None]
        return min(vals) if vals else None

    def to_dict(self) -> dict:
        return {
            "keyframes": [d.to_dict() for d in self.keyframes],
            "coverage": round(float(self.coverage), 4),
            "mean_vote_margin": round(float(self.mean_vote_margin), 4),
            "border_cut": self.border_cut,
        }


@dataclass
class TransferVotes:
    """The per-keyframe nearest neighbours of the mesh vertices near the wound, kept to re-vote any subset.

    ``vertices``: indices of the mesh vertices that vote (those within ``roi_margin_m`` of the box
    of all keyframes' wound points); every other vertex is not wound and not covered.
    ``dist[j]``, ``label[j]``: (R, k) distances and wound labels of keyframe j's k nearest points,
    sorted by distance, for the R voting vertices.
    """

    keyframe_indices: list[int]
    weights: np.ndarray  # (J,)
    dist: np.ndarray  # (J, R, k)
    label: np.ndarray  # (J, R, k) bool
    faces: np.ndarray
    config: TransferConfig
    vertices: np.ndarray | None = None  # (R,) mesh vertex ids; None = every vertex
    n_vertices: int | None = None
    projected: np.ndarray | None = None  # (J, R) mask at the vertex's pixel in keyframe j; NaN = not seen there
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def vertex_votes(self, use: Sequence[int] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(wound vote fraction per mesh vertex 0..1, covered per vertex) from the keyframes at positions ``use``."""
        J, R, k = self.dist.shape
        sel = np.arange(J) if use is None else np.asarray(list(use), int)
        key = tuple(sel.tolist())
        if key in self._cache:
            frac, covered = self._cache[key]
            return frac.copy(), covered.copy()
        V = self.n_vertices if self.n_vertices is not None else R
        frac_full, cov_full = np.zeros(V), np.zeros(V, bool)
        if sel.size == 0 or R == 0:
            return frac_full, cov_full
        kk = min(self.config.k, sel.size * k)
        if sel.size == 1:  # one keyframe's list is already its k nearest, sorted
            d, lab = self.dist[sel[0]], self.label[sel[0]]
            w = np.full(d.shape, float(self.weights[sel[0]]))
        else:
            d = self.dist[sel].transpose(1, 0, 2).reshape(R, -1)  # (R, |sel|*k)
            lab = self.label[sel].transpose(1, 0, 2).reshape(R, -1)
            # the pooled k nearest; a stable sort so that ties between keyframes at exactly the same
            # distance are broken by keyframe order, the same on every run and every machine
            order = np.argsort(d, axis=1, kind="stable")[:, :kk]
            d = np.take_along_axis(d, order, 1)
            lab = np.take_along_axis(lab, order, 1)
            w = self.weights[sel][order // k]
        near = d <= self.config.max_distance_m
        covered = near.any(axis=1)
        # A vertex with a near neighbour votes with its near ones only; one with none votes with all k.
        use_w = np.where((near | ~covered[:, None]) & np.isfinite(d), w, 0.0)
        total = use_w.sum(axis=1)
        wound = (use_w * lab).sum(axis=1)
        frac = np.where(total > 0, wound / np.maximum(total, 1e-300), 0.0)
        if self.projected is not None and self.config.projection != "off":
            pv = self.projected[sel]
            seen = np.isfinite(pv)
            pw = self.weights[sel][:, None] * seen
            den = pw.sum(axis=0)
            num = (pw * np.where(seen, pv, 0.0)).sum(axis=0)
            if self.config.projection_smoothing > 0:
                # average over the mesh's 1-ring a few times: one vertex's pixel lands either side of a
                # mask edge on noise alone, and single flipped vertices make the outline ragged
                A = self._adjacency()
                p_raw = np.where(den > 0, num / np.maximum(den, 1e-300), 0.0)
                w0 = den
                for _ in range(self.config.projection_smoothing):
                    num, den = A @ num, A @ den
                pf = np.where(den > 0, num / np.maximum(den, 1e-300), 0.0)
                if self.config.projection_twicing:
                    # Tukey's twicing, S + S(I - S): the average's 0.5 level moves inwards where the
                    # outline is convex (a tip), by the smoothing's own bias; estimate it and put it back
                    r_num = w0 * (p_raw - pf)
                    for _ in range(self.config.projection_smoothing):
                        r_num = A @ r_num
                    pf = np.clip(pf + np.where(den > 0, r_num / np.maximum(den, 1e-300), 0.0), 0.0, 1.0)
            else:
                pf = np.where(den > 0, num / np.maximum(den, 1e-300), 0.0)
            if self.config.projection == "max":
                frac = np.where(den > 0, np.maximum(frac, pf), frac)
            else:
                frac = np.where(den > 0, pf, frac)
        if self.vertices is None:
            frac_full, cov_full = frac, covered
        else:
            frac_full[self.vertices], cov_full[self.vertices] = frac, covered
        self._cache[key] = (frac_full, cov_full)
        return frac_full.copy(), cov_full.copy()

    def _adjacency(self):
        """(R, R) sparse 1-ring adjacency (with the vertex itself) of the voting vertices."""
        if "_adj" in self._cache:
            return self._cache["_adj"]
        from scipy import sparse

        R = self.dist.shape[1]
        if self.vertices is None:
            loc = np.arange(R)
            n = R
        else:
            n = self.n_vertices
            loc = -np.ones(n, np.int64)
            loc[self.vertices] = np.arange(R)
        F = loc[self.faces] if self.vertices is not None else self.faces
        e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
        e = e[(e >= 0).all(axis=1)]
        i = np.concatenate([e[:, 0], e[:, 1], np.arange(R)])
        j = np.concatenate([e[:, 1], e[:, 0], np.arange(R)])
        A = sparse.csr_matrix((np.ones(len(i)), (i, j)), shape=(R, R))
        A.data[:] = 1.0  # duplicates summed: each neighbour once
        self._cache["_adj"] = A
        return A

    def labels(self, use: Sequence[int] | None = None) -> WoundLabels:
        frac, _ = self.vertex_votes(use)
        vl = frac > 0.5
        return WoundLabels(face_labels_from_vertices(self.faces, vl, self.config.face_rule), vl, frac)


def face_labels_from_vertices(faces: np.ndarray, vertex_labels: np.ndarray, rule: FaceRule = "majority") -> np.ndarray:
    """Face labels from vertex labels: ``majority`` ≥ 2 of 3, ``all`` 3 of 3, ``any`` ≥ 1 of 3."""
    n = vertex_labels[faces].sum(axis=1) if len(faces) else np.zeros(0, int)
    need = {"majority": 2, "all": 3, "any": 1}[rule]
    return np.asarray(n >= need, bool)


@dataclass
class TransferResult:
    labels: WoundLabels
    diagnostics: TransferDiagnostics
    votes: TransferVotes


def lift_keyframe(
    view: KeyframeView,
    intrinsics: CameraIntrinsics,
    *,
    stride: int = 2,
    bounds_m: np.ndarray | None = None,
    window_px: tuple[int, int, int, int] | None = None,
    only_wound: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """A keyframe's valid depth pixels → (points (N, 3) in the reference frame, wound label (N,)).

    ``window_px`` = (u0, v0, u1, v1), end-exclusive: lift only that part of the image;
    ``only_wound``: lift only the mask's pixels; ``bounds_m`` (2, 3): keep the points inside that box.
    """
    H, W = view.depth_m.shape
    if (H, W) != (intrinsics.height, intrinsics.width):
        raise InputError(
            f"keyframe {view.index}: depth is {W}x{H}, intrinsics say {intrinsics.width}x{intrinsics.height}"
        )
    u0, v0, u1, v1 = window_px if window_px is not None else (0, 0, W, H)
    u0, v0 = u0 - u0 % stride, v0 - v0 % stride  # on the full image's pixel grid of that stride
    z = view.depth_m[v0:v1:stride, u0:u1:stride]
    ok = np.isfinite(z) & (z > 0)
    if only_wound:
        ok &= view.mask[v0:v1:stride, u0:u1:stride]
    v, u = np.nonzero(ok)
    z = z[v, u]
    u, v = u * stride + u0, v * stride + v0
    lab = view.mask[v, u]
    p = intrinsics.backproject(u, v, z)
    T = view.T_reference_keyframe
    # explicit products, not p @ R.T: an (N, 3) @ (3, 3) matmul went through multithreaded BLAS at
    # 64 ms wall / 26 ms CPU for 77k points on the shared 2-core machine; this takes 3 ms
    pts = np.einsum("ij,nj->ni", T[:3, :3], p) + T[:3, 3]
    if bounds_m is not None:
        keep = np.all((pts >= bounds_m[0]) & (pts <= bounds_m[1]), axis=1)
        pts, lab = pts[keep], lab[keep]
    return pts, lab


def _window_of_box(
    box_m: np.ndarray, view: KeyframeView, intrinsics: CameraIntrinsics
) -> tuple[int, int, int, int] | None:
    """The pixel window (u0, v0, u1, v1) of a keyframe that sees the reference-frame box (2, 3); None = empty."""
    corners = np.array([[box_m[i, 0], box_m[j, 1], box_m[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    T = np.linalg.inv(view.T_reference_keyframe)
    c = corners @ T[:3, :3].T + T[:3, 3]
    W, H = intrinsics.width, intrinsics.height
    if np.any(c[:, 2] <= 1e-6):  # the box reaches behind the camera: the whole image
        return 0, 0, W, H
    uv = intrinsics.project(c)
    u0, v0 = np.floor(uv.min(axis=0)).astype(int)
    u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 1
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, W), min(v1, H)
    return None if u0 >= u1 or v0 >= v1 else (int(u0), int(v0), int(u1), int(v1))


def _projected_mask(
    points_m: np.ndarray, view: KeyframeView, intrinsics: CameraIntrinsics, tolerance_m: float
) -> np.ndarray:
    """The keyframe's mask at each reference-frame point's pixel (1/0), NaN where the keyframe does not see it.

    Not seen: outside the image, behind the camera, no depth reading there, or farther than the
    depth read there by more than ``tolerance_m`` (something in front hides it).
    """
    T = np.linalg.inv(view.T_reference_keyframe)
    p = points_m @ T[:3, :3].T + T[:3, 3]
    out = np.full(len(p), np.nan)
    front = p[:, 2] > 1e-6
    if not front.any():
        return out
    uv = np.full((len(p), 2), -1.0)
    uv[front] = intrinsics.project(p[front])
    u = np.round(uv[:, 0]).astype(int)
    v = np.round(uv[:, 1]).astype(int)
    H, W = view.depth_m.shape
    ok = front & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    idx = np.flatnonzero(ok)
    z = view.depth_m[v[idx], u[idx]]
    vis = np.isfinite(z) & (z > 0) & (p[idx, 2] <= z + tolerance_m)
    idx = idx[vis]
    out[idx] = view.mask[v[idx], u[idx]].astype(float)
    return out


def transfer_labels(
    mesh: Mesh,
    views: Sequence[KeyframeView],
    intrinsics: CameraIntrinsics,
    *,
    config: TransferConfig = TransferConfig(),
) -> TransferResult:
    """Label the mesh's vertices and faces from the keyframes' masks (the reference K-NN method).

    Only the mesh around the wound votes: the vertices within ``roi_margin_m`` of the box of all
    keyframes' wound points, from the points of each keyframe within ``crop_margin_m`` of that
    region (the part of its image that sees it).  That is the full method's result for every vertex
    with a point within ``max_distance_m`` (the points it drops are farther than that from every
    voting vertex); a vertex outside the region has no wound point within ``roi_margin_m`` and is not
    wound.  pis4 (29k-vertex mesh, 4 keyframes; 17k vertices vote, ~10k points lifted per keyframe
    instead of 74k): 0.43 s → 0.12 s CPU, the same labels.

    Raises :class:`InputError` for an empty mesh or no keyframes; a keyframe with no valid depth
    simply contributes nothing (its diagnostics say so).
    """
    from scipy.spatial import cKDTree

    if mesh.n_vertices == 0:
        raise InputError("label transfer: the mesh has no vertices")
    if not views:
        raise InputError("label transfer: no keyframes given")
    V, k = mesh.n_vertices, config.k
    mesh_box = np.stack(
        [mesh.vertices_m.min(axis=0) - config.crop_margin_m, mesh.vertices_m.max(axis=0) + config.crop_margin_m]
    )
    wound = [lift_keyframe(v, intrinsics, stride=1, bounds_m=mesh_box, only_wound=True)[0] for v in views]
    wound_all = np.concatenate(wound) if any(len(w) for w in wound) else np.zeros((0, 3))
    J = len(views)
    if len(wound_all):
        roi = np.stack([wound_all.min(axis=0) - config.roi_margin_m, wound_all.max(axis=0) + config.roi_margin_m])
        vids = np.flatnonzero(np.all((mesh.vertices_m >= roi[0]) & (mesh.vertices_m <= roi[1]), axis=1))
        if len(vids):
            roi = np.stack([mesh.vertices_m[vids].min(axis=0), mesh.vertices_m[vids].max(axis=0)])
        pts_box = np.stack(
            [
                np.maximum(roi[0] - config.crop_margin_m, mesh_box[0]),
                np.minimum(roi[1] + config.crop_margin_m, mesh_box[1]),
            ]
        )
    else:  # no wound anywhere: nothing to vote on
        vids, pts_box = np.zeros(0, int), None
    R = len(vids)
    query = mesh.vertices_m[vids]
    dist = np.full((J, R, k), np.inf)
    label = np.zeros((J, R, k), bool)
    weights = np.ones(J)
    diags = []
    covered_by = np.zeros((J, R), bool)
    for j, view in enumerate(views):
        cut = wound_touches_border(view.mask, config.border_margin_px)
        weights[j] = config.border_weight if cut else 1.0
        win = None if pts_box is None else _window_of_box(pts_box, view, intrinsics)
        if win is None or R == 0:
            pts, lab = np.zeros((0, 3)), np.zeros(0, bool)
        else:
            pts, lab = lift_keyframe(view, intrinsics, stride=config.pixel_stride, bounds_m=pts_box, window_px=win)
        if len(pts):
            kk = min(k, len(pts))
            d, idx = cKDTree(pts).query(query, k=kk)
            d, idx = d.reshape(R, kk), idx.reshape(R, kk)
            dist[j, :, :kk] = d
            label[j, :, :kk] = lab[idx]
            covered_by[j] = d[:, 0] <= config.max_distance_m
        diags.append(
            KeyframeDiagnostics(
                view.index, int(len(pts)), int(lab.sum()), cut, float(weights[j]), int(covered_by[j].sum()), None
            )
        )
    projected = None
    if config.projection != "off" and R:
        projected = np.full((J, R), np.nan)
        for j, view in enumerate(views):
            projected[j] = _projected_mask(query, view, intrinsics, config.visibility_tolerance_m)
    votes = TransferVotes([v.index for v in views], weights, dist, label, mesh.faces, config, vids, V, projected)
    frac, covered = votes.vertex_votes()
    consensus = frac > 0.5
    labels = WoundLabels(face_labels_from_vertices(mesh.faces, consensus, config.face_rule), consensus, frac)
    for j, dg in enumerate(diags):
        own = votes.vertex_votes([j])[0][vids] > 0.5
        seen = covered_by[j]
        cons = consensus[vids]
        inter = np.count_nonzero(own & cons & seen)
        union = np.count_nonzero((own | cons) & seen)
        dg.agreement_iou = inter / union if union else None
    nw = max(int(consensus.sum()), 1)
    coverage = float(np.count_nonzero(covered & consensus)) / nw if consensus.any() else 0.0
    margin = float(np.abs(frac[consensus] - 0.5).mean() * 2) if consensus.any() else 0.0
    diag = TransferDiagnostics(diags, coverage, margin)
    log.info(
        "label transfer: %d of %d vertices wound (%d voting), %d of %d faces; coverage %.2f; border-cut keyframes %s",
        int(consensus.sum()),
        V,
        R,
        int(labels.face_labels.sum()),
        mesh.n_faces,
        coverage,
        diag.border_cut,
    )
    return TransferResult(labels, diag, votes)
