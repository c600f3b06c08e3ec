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
from dataclasses import dataclass, field
from typing import Literal, Sequence

import numpy as np

from .errors import InputError
from .types import CameraIntrinsics, Mesh, WoundLabels, apply

log = logging.getLogger(__name__)

FaceRule = Literal["majority", "all", "any"]


@dataclass(frozen=True)
class TransferConfig:
    """Parameters of the label transfer.

    k: neighbours per vertex (the reference method's K).
    max_distance_m: neighbours farther than this do not vote (unless a vertex has none nearer).
    pixel_stride: lift every n-th pixel in both directions (2 → a quarter of the pixels).
    border_margin_px: a wound pixel this close to the image edge means the wound is cut by the border.
    border_weight: vote weight of a keyframe whose wound is cut by the border (1 = no penalty).
    face_rule: "majority" (≥ 2 of 3 vertices), "all" (3 of 3) or "any" (≥ 1 of 3).
    crop_margin_m: points farther than this outside the mesh's bounding box are not lifted.
    """

    k: int = 9
    max_distance_m: float = 0.004
    pixel_stride: int = 2
    border_margin_px: int = 2
    border_weight: float = 0.5
    face_rule: FaceRule = "majority"
    crop_margin_m: float = 0.01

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
            raise InputError(f"keyframe {self.index}: mask {self.mask.shape} and depth {self.depth_m.shape} "
                             f"must be the same H×W")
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
    covered_vertices: int  # mesh vertices with one of this keyframe's points within max_distance_m
    agreement_iou: float | None  # IoU of this keyframe's own labels with the consensus, on the vertices it covers

    def to_dict(self) -> dict:
        return {"index": self.index, "points": self.points, "wound_points": self.wound_points,
                "border_cut": self.border_cut, "weight": self.weight,
                "covered_vertices": self.covered_vertices,
                "agreement_iou": None if self.agreement_iou is None else round(float(self.agreement_iou), 4)}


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
        return {"keyframes": [d.to_dict() for d in self.keyframes], "coverage": round(float(self.coverage), 4),
                "mean_vote_margin": round(float(self.mean_vote_margin), 4), "border_cut": self.border_cut}


@dataclass
class TransferVotes:
    """The per-keyframe nearest neighbours of every mesh vertex, kept to re-vote any subset of keyframes.

    ``dist[j]``, ``label[j]``: (V, k) distances and wound labels of keyframe j's k nearest points.
    """

    keyframe_indices: list[int]
    weights: np.ndarray  # (J,)
    dist: np.ndarray  # (J, V, k)
    label: np.ndarray  # (J, V, k) bool
    faces: np.ndarray
    config: TransferConfig

    def vertex_votes(self, use: Sequence[int] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(wound vote fraction per vertex 0..1, covered per vertex) from the keyframes at positions ``use``."""
        J, V, k = self.dist.shape
        sel = np.arange(J) if use is None else np.asarray(list(use), int)
        if sel.size == 0:
            return np.zeros(V), np.zeros(V, bool)
        d = self.dist[sel].transpose(1, 0, 2).reshape(V, -1)  # (V, |sel|*k)
        lab = self.label[sel].transpose(1, 0, 2).reshape(V, -1)
        w = np.repeat(self.weights[sel], k)[None, :].repeat(V, axis=0)
        kk = min(self.config.k, d.shape[1])
        order = np.argpartition(d, kk - 1, axis=1)[:, :kk]  # the pooled k nearest
        d = np.take_along_axis(d, order, 1)
        lab = np.take_along_axis(lab, order, 1)
        w = np.take_along_axis(w, order, 1)
        near = d <= self.config.max_distance_m
        covered = near.any(axis=1)
        # A vertex with a near neighbour votes with its near ones only; one with none votes with all k.
        use_w = np.where(near | ~covered[:, None], w, 0.0)
        use_w = np.where(np.isfinite(d), use_w, 0.0)
        total = use_w.sum(axis=1)
        wound = (use_w * lab).sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            frac = np.where(total > 0, wound / np.maximum(total, 1e-300), 0.0)
        return frac, covered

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


def lift_keyframe(view: KeyframeView, intrinsics: CameraIntrinsics, *, stride: int = 2,
                  bounds_m: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A keyframe's valid depth pixels → (points (N, 3) in the reference frame, wound label (N,))."""
    H, W = view.depth_m.shape
    if (H, W) != (intrinsics.height, intrinsics.width):
        raise InputError(f"keyframe {view.index}: depth is {W}x{H}, intrinsics say "
                         f"{intrinsics.width}x{intrinsics.height}")
    vv, uu = np.mgrid[0:H:stride, 0:W:stride]
    z = view.depth_m[vv, uu]
    ok = np.isfinite(z) & (z > 0)
    u, v, z = uu[ok], vv[ok], z[ok]
    lab = view.mask[v, u]
    pts = apply(view.T_reference_keyframe, intrinsics.backproject(u, v, z))
    if bounds_m is not None:
        keep = np.all((pts >= bounds_m[0]) & (pts <= bounds_m[1]), axis=1)
        pts, lab = pts[keep], lab[keep]
    return pts, lab


def transfer_labels(mesh: Mesh, views: Sequence[KeyframeView], intrinsics: CameraIntrinsics, *,
                    config: TransferConfig = TransferConfig()) -> TransferResult:
    """Label the mesh's vertices and faces from the keyframes' masks (the reference K-NN method).

    Raises :class:`InputError` for an empty mesh or no keyframes; a keyframe with no valid depth
    simply contributes nothing (its diagnostics say so).
    """
    from scipy.spatial import cKDTree

    if mesh.n_vertices == 0:
        raise InputError("label transfer: the mesh has no vertices")
    if not views:
        raise InputError("label transfer: no keyframes given")
    V, k = mesh.n_vertices, config.k
    lo = mesh.vertices_m.min(axis=0) - config.crop_margin_m
    hi = mesh.vertices_m.max(axis=0) + config.crop_margin_m
    J = len(views)
    dist = np.full((J, V, k), np.inf)
    label = np.zeros((J, V, k), bool)
    weights = np.ones(J)
    diags = []
    covered_by = np.zeros((J, V), bool)
    for j, view in enumerate(views):
        pts, lab = lift_keyframe(view, intrinsics, stride=config.pixel_stride, bounds_m=np.stack([lo, hi]))
        cut = wound_touches_border(view.mask, config.border_margin_px)
        weights[j] = config.border_weight if cut else 1.0
        if len(pts):
            kk = min(k, len(pts))
            d, idx = cKDTree(pts).query(mesh.vertices_m, k=kk)
            d, idx = d.reshape(V, kk), idx.reshape(V, kk)
            dist[j, :, :kk] = d
            label[j, :, :kk] = lab[idx]
            covered_by[j] = d[:, 0] <= config.max_distance_m
        diags.append(KeyframeDiagnostics(view.index, int(len(pts)), int(lab.sum()), cut, float(weights[j]),
                                         int(covered_by[j].sum()), None))
    votes = TransferVotes([v.index for v in views], weights, dist, label, mesh.faces, config)
    frac, covered = votes.vertex_votes()
    consensus = frac > 0.5
    labels = WoundLabels(face_labels_from_vertices(mesh.faces, consensus, config.face_rule), consensus, frac)
    for j, dg in enumerate(diags):
        own = votes.vertex_votes([j])[0] > 0.5
        seen = covered_by[j]
        inter = np.count_nonzero(own & consensus & seen)
        union = np.count_nonzero((own | consensus) & seen)
        dg.agreement_iou = inter / union if union else None
    nw = max(int(consensus.sum()), 1)
    coverage = float(np.count_nonzero(covered & consensus)) / nw if consensus.any() else 0.0
    margin = float(np.abs(frac[consensus] - 0.5).mean() * 2) if consensus.any() else 0.0
    diag = TransferDiagnostics(diags, coverage, margin)
    log.info("label transfer: %d of %d vertices wound, %d of %d faces; coverage %.2f; border-cut keyframes %s",
             int(consensus.sum()), V, int(labels.face_labels.sum()), mesh.n_faces, coverage, diag.border_cut)
    return TransferResult(labels, diag, votes)
