"""Capture → keyframes → registration → fusion → meshing: one surface of the wound.

:func:`run_reconstruction` is the entry point the CLI, the UI and the
measurement pipeline share.  The result is a :class:`Reconstruction`: the mesh
in metres in the reference keyframe's camera frame (OpenCV axes) with
per-vertex colour, every keyframe (kept and dropped, with the reason), the
fused cloud and the time each stage took.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError, ReconstructionError
from ..fusion import FusedCloud, FusionOptions, fuse_keyframes
from ..io import write_json, write_poses
from ..keyframes import select_keyframes
from ..markers import MARKER_DICTIONARY, aruco_detector
from ..meshing import (
    ALL_MESHERS,
    AlphaShapeOptions,
    BallPivotingOptions,
    BSplineOptions,
    DiGSOptions,
    PoissonOptions,
    mesh_points,
)
from ..progress import ProgressFn
from ..registration import REGISTRATION_METHODS, KeyframeResult, MarkerOptions, OdometryOptions, register
from ..results import ReconstructionRecord
from ..types import Capture, Mesh

log = logging.getLogger(__name__)


__all__ = ["ReconstructConfig", "Reconstruction", "KeyframeResult", "LazyMasks", "run_reconstruction"]


class LazyMasks(Mapping):
    """Wound masks made on first use: frame index → bool H×W mask, ``compute(index)`` called once per frame.

    For masks that cost something to make (the segmentation model's): :func:`run_reconstruction` asks only for
    the frames keyframe selection looks at (the evenly spaced candidates and any neighbour tried in place of
    one) — 4 of a 40-frame sweep — instead of every frame.  Every frame index of ``indices`` is "in" it;
    iterating it (``items()``, ``values()``) would compute them all: :attr:`computed` holds those made so far.
    """

    def __init__(self, compute: Callable[[int], np.ndarray], indices: Iterable[int], shape: tuple[int, int]) -> None:
        self._compute = compute
        self._indices = frozenset(int(i) for i in indices)
        self._shape = tuple(shape)
        self.computed: dict[int, np.ndarray] = {}

    def __getitem__(self, index: int) -> np.ndarray:
        index = int(index)
        if index not in self._indices:
            raise KeyError(index)
        m = self.computed.get(index)
        if m is None:
            m = np.asarray(self._compute(index), bool)
            if m.shape != self._shape:
                raise InputError(
                    f"mask of frame {index}: expected {self._shape[1]}x{self._shape[0]} like the frames, "
                    f"got shape {m.shape}"
                )
            self.computed[index] = m
        return m

    def __contains__(self, index) -> bool:
        try:
            return int(index) in self._indices
        except (TypeError, ValueError):
            return False

    def __iter__(self):
        return iter(sorted(self._indices))

    def __len__(self) -> int:
        return len(self._indices)


@dataclass(frozen=True)
class ReconstructConfig:
    """Everything that decides a reconstruction (the CLI and the UI read the same defaults).

    keyframes: number of evenly spaced keyframes (the paper uses 4); ignored when ``frame_ids`` is given.
    frame_ids: explicit frame indices (0-based, capture order); the first is the reference.
    registration: ``"odometry"`` (tracked RGB-D odometry, Park et al. 2017) or ``"markers"`` (two ArUco markers).
    mesher: ``"bspline"`` (default), ``"poisson"``, ``"ball-pivoting"``, ``"alpha-shape"`` or ``"digs"`` (the
        optional ``neural`` extra; without it the configuration is refused with the install line).
    marker_dictionary: OpenCV ArUco dictionary of the markers.
    marker_side_m: printed side length of each marker, metres.
    min_kept_keyframes: fewer keyframes kept than this (the reference included) → ReconstructionError.
    min_valid_depth: a keyframe candidate with less valid depth than this fraction of its wound region
        is swapped for a neighbour.
    reference: ``"best"`` (odometry: the keyframe that sees the wound best is the reference,
        :func:`~woundview.keyframes.view_score`) or ``"first"`` (the sweep's first keyframe); marker
        registration and ``frame_ids`` always use the first.
    odometry: the odometry's parameters (:class:`~woundview.registration.OdometryOptions`).
    markers_side_tolerance: warn when a marker's measured side is off by more than this fraction.
    fusion: cropping and outlier removal (:class:`~woundview.fusion.FusionOptions`).
    bspline, poisson, ball_pivoting, alpha_shape, digs: each mesher's options.
    """

    keyframes: int = 4
    frame_ids: tuple[int, ...] | None = None
    registration: str = "odometry"
    mesher: str = "bspline"
    marker_dictionary: str = MARKER_DICTIONARY
    marker_side_m: float = 0.013
    min_kept_keyframes: int = 2
    min_valid_depth: float = 0.5
    reference: str = "best"
    odometry: OdometryOptions = field(default_factory=OdometryOptions)
    markers_side_tolerance: float = 0.05
    fusion: FusionOptions = field(default_factory=FusionOptions)
    bspline: BSplineOptions = field(default_factory=BSplineOptions)
    poisson: PoissonOptions = field(default_factory=PoissonOptions)
    ball_pivoting: BallPivotingOptions = field(default_factory=BallPivotingOptions)
    alpha_shape: AlphaShapeOptions = field(default_factory=AlphaShapeOptions)
    digs: DiGSOptions = field(default_factory=DiGSOptions)

    def __post_init__(self) -> None:
        if self.registration not in REGISTRATION_METHODS:
            raise InputError(f"registration {self.registration!r}: expected one of {', '.join(REGISTRATION_METHODS)}")
        if self.mesher not in ALL_MESHERS:
            raise InputError(f"mesher {self.mesher!r}: expected one of {', '.join(ALL_MESHERS)}")
        if self.mesher == "digs":  # refused before a capture is read, not after minutes of registration
            from ..neural_surface import require_neural

            require_neural()
        if self.frame_ids is None and (not isinstance(self.keyframes, int) or self.keyframes < 1):
            raise InputError(f"keyframes: expected a positive integer, got {self.keyframes!r}")
        if self.frame_ids is not None:
            object.__setattr__(self, "frame_ids", tuple(int(i) for i in self.frame_ids))
        if not (self.marker_side_m > 0):
            raise InputError(f"marker side: expected a positive length in metres, got {self.marker_side_m!r}")
        if self.reference not in ("best", "first"):
            raise InputError(f"reference {self.reference!r}: expected 'best' or 'first'")
        if self.min_kept_keyframes < 1:
            raise InputError(f"min_kept_keyframes: expected >= 1, got {self.min_kept_keyframes}")

    def mesher_options(self):
        return {
            "bspline": self.bspline,
            "poisson": self.poisson,
            "ball-pivoting": self.ball_pivoting,
            "alpha-shape": self.alpha_shape,
            "digs": self.digs,
        }[self.mesher]

    def marker_options(self) -> MarkerOptions:
        return MarkerOptions(
            dictionary=self.marker_dictionary, side_m=self.marker_side_m, side_tolerance=self.markers_side_tolerance
        )


@dataclass
class Reconstruction:
    """The surface of one capture and how it was made.

    mesh: metres, reference camera frame, OpenCV axes, per-vertex colour.
    reference_frame: 0-based index of the reference keyframe in the capture's frame order.
    keyframes: every keyframe, the reference first, kept or dropped (with ``reason``).
    timings_s: seconds per stage (keyframes, tracking/refinement or markers, fusion, meshing, total).
    fit_residual_m: the B-spline or DiGS fit's RMS residual over inlier points (None for other meshers).
    cloud: the fused points in the reference frame.
    """

    mesh: Mesh
    reference_frame: int
    keyframes: list[KeyframeResult]
    timings_s: dict[str, float]
    fit_residual_m: float | None
    cloud: FusedCloud
    config: ReconstructConfig | None = None
    warnings: list[str] = field(default_factory=list)
    mesher_info: dict = field(default_factory=dict)
    registration_pairs: list = field(default_factory=list)  # odometry: the pose graph's keyframe pairs

    @property
    def kept(self) -> list[KeyframeResult]:
        return [k for k in self.keyframes if k.kept]

    def to_json(self) -> dict:
        """The content of ``reconstruction.json`` (:class:`~woundview.results.ReconstructionRecord`)."""
        return self.record().to_dict()

    def record(self) -> ReconstructionRecord:
        """What ``reconstruction.json`` holds, typed (schema ``woundview/reconstruction/1``)."""
        cfg = self.config
        return ReconstructionRecord(
            reference_frame=int(self.reference_frame),
            registration=None if cfg is None else cfg.registration,
            mesher=None if cfg is None else cfg.mesher,
            keyframes=[k.to_dict() for k in self.keyframes],
            kept_frames=[int(k.index) for k in self.kept],
            dropped=[{"index": int(k.index), "reason": k.reason} for k in self.keyframes if not k.kept],
            timings_s={k: float(v) for k, v in self.timings_s.items()},
            fit_residual_m=None if self.fit_residual_m is None else float(self.fit_residual_m),
            points=int(len(self.cloud)),
            points_per_keyframe={str(k): int(v) for k, v in self.cloud.points_per_keyframe.items()},
            rim_steepness=self.cloud.rim_steepness,
            region={
                "centre_m": [float(x) for x in self.cloud.region_centre_m],
                "wound_radius_m": float(self.cloud.region_radius_m),
                "crop_radius_m": float(self.cloud.crop_radius_m),
            },
            mesh={
                "vertices": int(self.mesh.n_vertices),
                "faces": int(self.mesh.n_faces),
                "frame": self.mesh.frame,
                **self.mesher_info,
            },
            warnings=list(self.warnings),
            registration_pairs=[e.to_dict() for e in self.registration_pairs],
        )

    def write(self, out_dir: str | Path) -> Path:
        """Write ``mesh.ply``, ``poses.txt`` (kept keyframes, reference = identity) and ``reconstruction.json``."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        self.mesh.save_ply(out / "mesh.ply")
        write_poses(out / "poses.txt", [(k.index, k.T_reference_keyframe) for k in self.kept])
        write_json(out / "reconstruction.json", self.to_json())
        return out


def _stage(progress: ProgressFn | None, lo: float, hi: float) -> ProgressFn | None:
    if progress is None:
        return None
    return lambda msg, frac: progress(msg, lo + (hi - lo) * max(0.0, min(1.0, frac)))


def _usable_markers(capture: Capture, options: MarkerOptions) -> Callable[[int], set[int]]:
    """Frame position → ids of the markers seen there with all four corners lifted to 3D."""
    from ..registration import detect_markers

    det = aruco_detector(options.dictionary)

    def seen(pos: int) -> set[int]:
        obs = detect_markers(capture.frames[pos], capture.intrinsics, options, det)
        return {m for m, o in obs.items() if np.all(np.isfinite(o.corners_m))}

    return seen


def run_reconstruction(
    capture: Capture,
    config: ReconstructConfig | None = None,
    *,
    masks: dict[int, np.ndarray] | None = None,
    progress: ProgressFn | None = None,
    on_keyframes: Callable[[list[int]], None] | None = None,
) -> Reconstruction:
    """Reconstruct the wound surface of ``capture``.

    ``masks`` (frame index → bool H×W wound mask) crop the surface to the
    wound region; without them the capture's own masks are used, and without
    those a centred region of the reference frame.  Raises
    :class:`~woundview.errors.InputError` for unusable arguments and
    :class:`~woundview.errors.ReconstructionError` when no trustworthy surface
    can be made (too few keyframes kept, no depth in the wound region);
    keyframes that fail registration are dropped with a reason and a warning.
    ``on_keyframes(frame indices, the reference first)`` is called once the keyframes are chosen.
    BLAS runs on one thread meanwhile (:func:`woundview.meshing.one_blas_thread`).
    """
    from ..meshing import one_blas_thread

    with one_blas_thread():
        return _run_reconstruction(capture, config, masks=masks, progress=progress, on_keyframes=on_keyframes)


def _run_reconstruction(
    capture: Capture, config: ReconstructConfig | None, *, masks, progress, on_keyframes
) -> Reconstruction:
    cfg = config or ReconstructConfig()
    if not isinstance(capture, Capture):
        raise InputError(f"run_reconstruction: expected a Capture, got {type(capture).__name__}")
    if len(capture) == 0:
        raise InputError("the capture has no frames")
    if masks is None:
        masks = capture.masks or None
    if masks and not isinstance(masks, LazyMasks):  # a LazyMasks checks each mask as it is made
        size = (capture.intrinsics.height, capture.intrinsics.width)
        for k, m in masks.items():
            if np.asarray(m).shape != size:
                raise InputError(
                    f"mask of frame {k}: expected {size[1]}x{size[0]} like the frames, got shape {np.asarray(m).shape}"
                )
        masks = {int(k): np.asarray(m, bool) for k, m in masks.items()}
    timings: dict[str, float] = {}
    warnings: list[str] = []
    t_all = time.perf_counter()

    t = time.perf_counter()
    markers_seen = None
    if cfg.registration == "markers" and cfg.frame_ids is None:
        markers_seen = _usable_markers(capture, cfg.marker_options())
    sel = select_keyframes(
        capture,
        cfg.keyframes,
        frame_ids=cfg.frame_ids,
        masks=masks,
        min_valid_depth=cfg.min_valid_depth,
        markers_seen=markers_seen,
        reference=cfg.reference if cfg.registration == "odometry" else "first",
    )
    warnings += [f"keyframe substituted: {s}" for s in sel.substitutions]
    if isinstance(masks, LazyMasks):  # made here, not inside the registration's own thread (run_pinned)
        for p in sel.positions:
            masks[capture.frames[p].index]
    timings["keyframes"] = time.perf_counter() - t
    if progress:
        progress("keyframes selected", 0.02)
    if on_keyframes is not None:
        on_keyframes([int(capture.frames[p].index) for p in sel.positions])

    t = time.perf_counter()
    reg = register(
        capture,
        sel.positions,
        cfg.registration,
        odometry=cfg.odometry,
        markers=cfg.marker_options(),
        masks=masks,
        progress=_stage(progress, 0.02, 0.7),
    )
    timings["registration"] = time.perf_counter() - t
    timings.update({f"registration_{k}": v for k, v in reg.timings_s.items()})
    warnings += reg.warnings
    for k in reg.keyframes:
        warnings += [f"keyframe {k.index}: {w}" for w in k.warnings]
        if not k.kept:
            warnings.append(f"keyframe {k.index} dropped: {k.reason}")
    n_kept = len(reg.kept)
    if n_kept < min(cfg.min_kept_keyframes, len(sel.positions)):
        reasons = "; ".join(f"frame {k.index}: {k.reason}" for k in reg.keyframes if not k.kept)
        raise ReconstructionError(
            f"only {n_kept} of {len(sel.positions)} keyframes could be registered "
            f"(need {cfg.min_kept_keyframes}): {reasons}"
        )

    if masks:
        # the surface is measured where the masks put the wound: registered keyframes that do not see it add
        # nothing to measure, and one that does is not a reconstruction (a wound outside most frames)
        masked = [k for k in reg.kept if k.index in masks]
        seen = [k.index for k in masked if masks[k.index].any()]
        need = min(cfg.min_kept_keyframes, len(sel.positions))
        if len(masked) >= need and len(seen) < need:
            raise ReconstructionError(
                f"the wound is in the masks of only {len(seen)} of the {len(masked)} "
                f"registered keyframes (frames {[k.index for k in masked]}; need {need}): "
                f"keep the wound in view through the sweep"
            )

    t = time.perf_counter()
    cloud = fuse_keyframes(capture, list(zip(sel.positions, reg.keyframes)), masks=masks, options=cfg.fusion)
    timings["fusion"] = time.perf_counter() - t
    if progress:
        progress("fused", 0.75)

    t = time.perf_counter()
    res = mesh_points(
        cloud.points_m, cloud.colors, cfg.mesher, options=cfg.mesher_options(), progress=_stage(progress, 0.75, 0.99)
    )
    timings["meshing"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t_all
    if progress:
        progress("meshed", 1.0)
    ref_index = capture.frames[sel.positions[0]].index
    log.info(
        "reconstruction: %d/%d keyframes kept, %d points, %d faces, %.2f s",
        n_kept,
        len(sel.positions),
        len(cloud),
        res.mesh.n_faces,
        timings["total"],
    )
    return Reconstruction(
        res.mesh,
        ref_index,
        reg.keyframes,
        timings,
        res.fit_residual_m,
        cloud,
        cfg,
        warnings,
        dict(res.info),
        list(reg.edges),
    )
