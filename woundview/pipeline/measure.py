"""Capture → reconstruction → masks → label transfer → measurements: the ``measure`` pipeline.

:func:`run_measure` is what the CLI, the UI and evaluations run.  A capture that cannot be
measured (no wound in any mask, the wound cut by the image border in every keyframe, no wound
faces left on the mesh, registration rejected) gives a *rejected* :class:`MeasureResult` — every
number None, the reason in its quality — not an exception.  Exceptions are kept for what the
user must fix (a missing model, bad options).

:func:`remeasure` reruns only transfer + measurement on an existing result with edited masks,
another wound bed or another head direction (the UI's corrections; well under 2 s).

Early results (``run_measure(..., partial=fn)``, for a display that shows the wound before the run
ends): ``fn(kind, payload)`` is called on the pipeline's thread, in this order, each at most once,
beside ``progress(message, fraction)`` (which keeps its messages and fractions):

* ``"masks"`` — ``{"masks": {frame index: bool H×W}, "reference_frame": int}``: the keyframes' wound
  masks (their outlines in the images; the reference first), as soon as the keyframes are chosen — before
  registration, which may still drop some;
* ``"surface"`` — ``{"mesh": Mesh, "reference_frame": int}``: the reconstructed surface (metres, reference
  camera frame; decimate it for a browser), before label transfer and measurement;
* ``"outline"`` — ``{"values": {key: value in its unit}, "boundary_m": (N, 3) array}``: the wound's
  outline and every number of ``measurements.json`` (``MEASUREMENT_KEYS``: area_mm2, perimeter_mm, …), the
  same values the result will hold, before their 1σ (the leave-one-keyframe-out jackknife) and verdicts —
  show them as preliminary until the result comes.

A rejected run may stop before any of them.  An exception raised by ``fn`` stops the run (as one raised
by ``progress`` does).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ReconstructionError
from ..measure import MeasurementConfig, MeasureOutcome, measure_wound, parse_head_direction
from ..progress import ProgressFn
from ..seg_uncertainty import median_edge
from ..transfer import KeyframeView, TransferConfig, TransferResult, transfer_labels, wound_touches_border
from ..types import MEASUREMENT_KEYS, CameraIntrinsics, Capture, Measurements, Mesh, Quality
from .model_masks import WoundSegmenter, _ModelMasks, _segmentation_quality, segmentation_confidence
from .overhang import detect_overhang

if TYPE_CHECKING:
    from .reconstruct import ReconstructConfig, Reconstruction


PartialFn = Callable[[str, dict], None]  # (kind, payload): see the module docstring

__all__ = ["MeasureConfig", "MeasureResult", "run_measure", "remeasure", "segmentation_confidence"]


def _reconstruct_config_default() -> ReconstructConfig:
    from .reconstruct import ReconstructConfig

    return ReconstructConfig()


@dataclass(frozen=True)
class MeasureConfig:
    """Everything ``measure`` can be told.

    reconstruct: the reconstruction's configuration (keyframes, frame_ids, registration, mesher, …).
    head_direction: image-up | image-down | image-left | image-right | "X,Y,Z" (reference camera frame).
    model: path of the segmentation model (None = the shipped one); unused when masks are given.
    crop: the segmenter's crop ("auto" or what :func:`woundview.segmentation.segment_capture` accepts).
    transfer, measurement: the stages' parameters.
    bed_rank: which wound region to measure (0 = the largest).
    edge_band_limit: the model's masks are "unsure of the edge" (every number but the max depth low
        confidence) when, in the median keyframe, the pixels near the wound with a wound probability between
        0.25 and 0.75 (or the model's threshold, where higher) are more than this fraction of the mask's area
        (see :func:`segmentation_confidence`).  A backstop for masks the edge σ does not describe: the edge's
        doubt itself is in each outline number's 1σ and judged with the area and volume
        (woundview.seg_uncertainty, woundview.measure.quality's tolerance rule).  The measured choice of the
        default: docs/segmentation.md §16.
    """

    reconstruct: ReconstructConfig = field(default_factory=_reconstruct_config_default)
    head_direction: str = "image-up"
    model: str | None = None
    crop: str | tuple[float, float] = "auto"
    transfer: TransferConfig = field(default_factory=TransferConfig)
    measurement: MeasurementConfig = field(default_factory=MeasurementConfig)
    bed_rank: int = 0
    edge_band_limit: float = 0.15

    def __post_init__(self) -> None:
        parse_head_direction(self.head_direction)  # raises InputError on a bad spec


@dataclass
class MeasureResult:
    """One ``measure`` run: the numbers, the surfaces and masks they came from, and how long it took."""

    measurements: Measurements
    config: MeasureConfig
    reconstruction: Reconstruction | None = None  # None when it failed
    masks: dict[int, np.ndarray] = field(default_factory=dict)  # the masks used (keyframes)
    mask_names: dict[int, str] = field(default_factory=dict)
    mask_source: str = ""
    views: list[KeyframeView] = field(default_factory=list)
    intrinsics: CameraIntrinsics | None = None
    transfer: TransferResult | None = None
    outcome: MeasureOutcome | None = None
    timings_s: dict[str, float] = field(default_factory=dict)
    segmentation: dict[int, dict] = field(default_factory=dict)  # per keyframe: the model's confidence
    model_name: str | None = None  # the segmentation model used (name, version, file)

    @property
    def status(self) -> str:
        return self.measurements.quality.status

    @property
    def rejected(self) -> bool:
        return self.status == "rejected"

    def wound_bed_mesh(self) -> Mesh | None:
        if self.outcome is None or self.outcome.bed_faces is None or self.reconstruction is None:
            return None
        mesh = self.reconstruction.mesh
        f = mesh.faces[self.outcome.bed_faces]
        used, inv = np.unique(f, return_inverse=True)
        colors = None if mesh.vertex_colors is None else mesh.vertex_colors[used]
        return Mesh(mesh.vertices_m[used], inv.reshape(-1, 3), colors, mesh.frame)

    def to_json(self) -> dict:
        """The content of ``measurements.json`` (schema ``woundview/measurements/1``)."""
        return self.measurements.to_dict()

    def write(self, out_dir: str | Path) -> Path:
        """Write measurements.json, mesh.ply, wound_bed.ply, poses.txt, reconstruction.json, boundary.json, masks/."""
        from ..io import write_json, write_mask

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        if self.reconstruction is not None:
            self.reconstruction.write(out)  # mesh.ply, poses.txt, reconstruction.json
            bed = self.wound_bed_mesh()
            if bed is not None:
                bed.save_ply(out / "wound_bed.ply")
        if self.outcome is not None:
            write_json(out / "boundary.json", self.outcome.boundary_json())
        for idx, m in sorted(self.masks.items()):
            write_mask(out / "masks" / f"{self.mask_names.get(idx, f'{idx:06d}')}.png", m)
        write_json(out / "measurements.json", self.to_json())
        return out


def _versions(model: str | None) -> dict:
    from importlib import metadata

    from .. import __version__

    v: dict[str, Any] = {"woundview": __version__}
    for pkg in ("numpy", "scipy", "open3d", "trimesh", "onnxruntime"):
        try:
            v[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            v[pkg] = None
    v["model"] = model
    return v


def _keyframes_json(recon: Reconstruction, transfer: TransferResult | None) -> dict:
    diag = {} if transfer is None else {d.index: d for d in transfer.diagnostics.keyframes}
    rows = []
    for k in recon.keyframes:
        d = diag.get(k.index)
        rows.append(
            {
                "index": int(k.index),
                "kept": bool(k.kept),
                "reason": k.reason,
                "fitness": None if k.fitness is None else float(k.fitness),
                "rmse_m": None if k.rmse_m is None else float(k.rmse_m),
                "border_cut": None if d is None else d.border_cut,
                "agreement_iou": None if d is None or d.agreement_iou is None else round(d.agreement_iou, 4),
            }
        )
    return {
        "kept": [r["index"] for r in rows if r["kept"]],
        "dropped": [{"index": r["index"], "reason": r["reason"]} for r in rows if not r["kept"]],
        "frames": rows,
    }


def _rejected(head_direction: str, reason: str) -> Measurements:
    """A rejected run's numbers (none) and the extras a measurement would have; :func:`_finish` adds the run's."""
    q = Quality()
    q.downgrade("rejected", reason)
    extra = {
        "head_direction": parse_head_direction(head_direction).to_dict(),
        "other_beds": {"count": 0, "areas_mm2": []},
    }
    return Measurements(quality=q, extra=extra)


def _rim_drop(recon: Reconstruction) -> float | None:
    """The raw depth's drop just inside the rim (metres, ``fusion.rim_steepness``), None when not measured."""
    rs = getattr(getattr(recon, "cloud", None), "rim_steepness", None) or {}
    d = rs.get("drop_mm_median")
    return None if d is None else float(d) * 1e-3


def _measure_stage(
    recon: Reconstruction,
    views: list[KeyframeView],
    intrinsics: CameraIntrinsics,
    config: MeasureConfig,
    *,
    head_direction: str | None = None,
    bed_rank: int | None = None,
    bed_face: int | None = None,
    transfer: TransferResult | None = None,
    timings: dict[str, float],
    segmentation: dict[int, dict] | None = None,
    partial: PartialFn | None = None,
) -> tuple[TransferResult, MeasureOutcome]:
    """Transfer (unless given) and measure (``views``: at least one with a wound in its mask)."""
    kept = [v for v in views if v.mask.any()]
    if transfer is None:
        t = time.perf_counter()
        transfer = transfer_labels(recon.mesh, views, intrinsics, config=config.transfer)
        timings["transfer"] = time.perf_counter() - t
    q = Quality()
    dropped = [k for k in recon.keyframes if not k.kept]
    if dropped:  # every number: the surface lost views
        q.downgrade(
            "low_confidence",
            "keyframe(s) dropped by registration: " + "; ".join(f"{k.index} ({k.reason})" for k in dropped),
        )
    if segmentation:
        _segmentation_quality(q, segmentation, {v.index: v.mask for v in views}, config.edge_band_limit)
    rmses = [k.rmse_m for k in recon.kept if k.rmse_m]
    surface_sigma = (
        recon.fit_residual_m if recon.fit_residual_m is not None else (float(np.median(rmses)) if rmses else 0.0)
    )
    t = time.perf_counter()
    outcome = measure_wound(
        recon.mesh,
        transfer.labels,
        head_direction=head_direction or config.head_direction,
        config=config.measurement,
        transfer=transfer,
        bed_rank=config.bed_rank if bed_rank is None else bed_rank,
        bed_face=bed_face,
        surface_sigma_m=surface_sigma,
        fit_residual_m=recon.fit_residual_m,
        quality=q,
        rim_drop_m=_rim_drop(recon),
        bspline_surface=getattr(getattr(recon, "config", None), "mesher", None) == "bspline",
        reconstructed=True,
        segmentation_edge=median_edge({i: c.get("edge") for i, c in (segmentation or {}).items()}),
        on_geometry=None
        if partial is None
        else (
            lambda g: partial(
                "outline",
                {
                    "values": {k: float(g.values_mm[k]) for k in MEASUREMENT_KEYS},
                    "boundary_m": np.asarray(g.boundary.smoothed_m, float),
                },
            )
        ),
    )
    timings["measurement"] = time.perf_counter() - t
    if outcome.geometry is not None and outcome.measurements.quality.status != "rejected":
        t = time.perf_counter()
        oh = detect_overhang(kept, intrinsics, outcome.geometry.cap)
        timings["overhang_check"] = time.perf_counter() - t
        outcome.measurements.extra["overhang"] = oh
        if oh["detected"]:  # every number: part of the bed is hidden under skin, its outline is not the cavity's
            outcome.measurements.quality.downgrade(
                "low_confidence",
                f"undermined wall: {100 * oh['fraction']:.1f} % of the bed seen deeper than "
                f"{oh['min_depth_mm']:g} mm lies under skin that another keyframe sees at the skin's level "
                f"(keyframe {oh['worst_pair'][0]} under keyframe {oh['worst_pair'][1]}); measuring under an "
                f"overhang is out of scope",
            )
    return transfer, outcome


def _finish(result: MeasureResult, t0: float) -> MeasureResult:
    m = result.measurements
    result.timings_s["total"] = time.perf_counter() - t0
    recon = result.reconstruction
    if recon is not None:
        timings = {f"reconstruction_{k}": float(v) for k, v in recon.timings_s.items()}
        timings.update(result.timings_s)
    else:
        timings = dict(result.timings_s)
    m.extra.update(
        {
            "reference_frame": None if recon is None else int(recon.reference_frame),
            "keyframes": None if recon is None else _keyframes_json(recon, result.transfer),
            "masks": {"source": result.mask_source, "frames": sorted(int(i) for i in result.masks)},
            "timings_s": {k: round(float(v), 4) for k, v in timings.items()},
            "versions": _versions(result.model_name or result.config.model),
            "segmentation": {str(i): c for i, c in sorted(result.segmentation.items())} or None,
            "units": {"lengths": "mm", "area": "mm2", "volume": "mm3", "meshes": "m, reference camera frame"},
        }
    )
    return result


def _views(capture_or_frames: Capture, recon: Reconstruction, masks: dict[int, np.ndarray]) -> list[KeyframeView]:
    out = []
    for k in recon.kept:
        if k.index not in masks:
            continue
        f = capture_or_frames.frame_by_index(k.index)
        out.append(KeyframeView(k.index, f.depth_m, np.asarray(masks[k.index], bool), k.T_reference_keyframe, f.name))
    return out


def run_measure(
    capture: Capture,
    config: MeasureConfig | None = None,
    *,
    masks: dict[int, np.ndarray] | None = None,
    progress: ProgressFn | None = None,
    segmenter: WoundSegmenter | None = None,
    partial: PartialFn | None = None,
) -> MeasureResult:
    """Measure the wound of ``capture``: reconstruction → masks → label transfer → measurements.

    Masks: ``masks`` (e.g. from ``--masks``) or else the capture's own ``masks/`` replace the model;
    without either the keyframes are segmented with ``segmenter`` (anything with
    :meth:`woundview.segmentation.Segmenter.segment`) or else ``config.model`` (None: the shipped
    model), and the model's confidence in each mask's edge enters the quality.  ``partial(kind, payload)``
    hears the early results listed in the module docstring.  The model's masks are
    made first, for the frames keyframe selection looks at (:class:`~woundview.pipeline.reconstruct.LazyMasks`),
    and bound the reconstruction as given masks do: the surface is fitted over the wound and its
    surroundings, not over the centred half of the frame (fewer points on finer knots: docs/reconstruction.md,
    "Speed").
    """
    from ..meshing import one_blas_thread

    with one_blas_thread():
        return _run_measure(capture, config, masks=masks, progress=progress, segmenter=segmenter, partial=partial)


def _run_measure(
    capture: Capture, config: MeasureConfig | None, *, masks, progress, segmenter, partial
) -> MeasureResult:
    from .reconstruct import run_reconstruction

    cfg = config or MeasureConfig()
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    given = masks if masks else (capture.masks or None)
    source = ("given" if masks else "capture") if given else "model"
    names = {f.index: f.name for f in capture.frames}
    if given is not None and not any(np.asarray(m).any() for m in given.values()):
        m = _rejected(cfg.head_direction, "no wound in any mask")
        return _finish(
            MeasureResult(m, cfg, masks=dict(given), mask_names=names, mask_source=source, timings_s=timings), t0
        )
    model = _ModelMasks(capture, cfg.model, cfg.crop, segmenter) if given is None else None
    if progress and model is not None:
        progress("segmenting keyframes", 0.0)
    mask_source = given if model is None else model.masks

    def chosen(frames: list[int]) -> None:  # run_reconstruction's keyframes, the reference first
        if partial is not None:
            partial(
                "masks",
                {
                    "masks": {i: np.asarray(mask_source[i], bool) for i in frames if i in mask_source},
                    "reference_frame": int(frames[0]),
                },
            )

    hooks = {} if partial is None else {"on_keyframes": chosen}
    try:
        recon = run_reconstruction(
            capture,
            cfg.reconstruct,
            masks=mask_source,
            progress=None if progress is None else (lambda msg, f: progress(msg, 0.85 * f)),
            **hooks,
        )
    except ReconstructionError as exc:
        m = _rejected(cfg.head_direction, f"reconstruction rejected: {exc}")
        if model is not None:
            timings["segmentation"] = model.seconds
        return _finish(
            MeasureResult(
                m,
                cfg,
                masks=dict(given or {}) if model is None else dict(model.masks.computed),
                mask_names=names,
                mask_source=source,
                timings_s=timings,
                segmentation=dict(model.confidence) if model is not None else {},
                model_name=None if model is None else model.model_name(),
            ),
            t0,
        )
    kept_ids = [k.index for k in recon.kept]
    seg_conf: dict[int, dict] = {}
    model_name = None
    if model is not None:  # made during keyframe selection (and so inside the reconstruction's seconds)
        used = {i: model.masks[i] for i in kept_ids}
        seg_conf = {i: model.confidence[i] for i in kept_ids}
        model_name = model.model_name()
        timings["segmentation"] = model.seconds
    else:
        used = {i: np.asarray(given[i], bool) for i in kept_ids if i in given}
    if progress:
        progress("masks ready", 0.9)
    if partial is not None:
        partial("surface", {"mesh": recon.mesh, "reference_frame": int(recon.reference_frame)})
    views = _views(capture, recon, used)
    result = MeasureResult(
        Measurements(),
        cfg,
        recon,
        used,
        names,
        source,
        views,
        capture.intrinsics,
        timings_s=timings,
        segmentation=seg_conf,
        model_name=model_name,
    )
    return _finish(_measure_into(result, partial=partial), t0)


def _measure_into(
    result: MeasureResult,
    *,
    head_direction: str | None = None,
    bed_rank: int | None = None,
    bed_face: int | None = None,
    transfer: TransferResult | None = None,
    partial: PartialFn | None = None,
) -> MeasureResult:
    cfg, recon = result.config, result.reconstruction
    views = result.views
    hd = head_direction or cfg.head_direction
    reject = None
    if not views:
        reject = "no mask for any kept keyframe"
    elif not any(v.mask.any() for v in views):
        reject = "no wound in any mask"
    elif all(wound_touches_border(v.mask, cfg.transfer.border_margin_px) for v in views if v.mask.any()):
        reject = "the wound is cut by the image border in every keyframe"
    if reject is None:
        transfer, outcome = _measure_stage(
            recon,
            views,
            result.intrinsics,
            cfg,
            head_direction=hd,
            bed_rank=bed_rank,
            bed_face=bed_face,
            transfer=transfer,
            timings=result.timings_s,
            segmentation=result.segmentation,
            partial=partial,
        )
        result.transfer, result.outcome = transfer, outcome
        result.measurements = outcome.measurements
    else:
        result.transfer, result.outcome = None, None
        result.measurements = _rejected(hd, reject)
    return result


def remeasure(
    result: MeasureResult,
    *,
    masks: dict[int, np.ndarray] | None = None,
    bed_rank: int | None = None,
    bed_face: int | None = None,
    head_direction: str | None = None,
) -> MeasureResult:
    """Rerun transfer + measurement of an existing result (no reconstruction, no segmentation).

    ``masks`` replace the masks of the keyframes they name (edited in the UI); ``bed_rank`` /
    ``bed_face`` pick another wound region; ``head_direction`` another head-to-toe direction.
    The transfer is reused when only the bed or the head direction changes.
    """
    if result.reconstruction is None:
        raise ReconstructionError("cannot remeasure: this result has no reconstruction")
    t0 = time.perf_counter()
    new_masks = dict(result.masks)
    if masks:
        new_masks.update({int(k): np.asarray(v, bool) for k, v in masks.items()})
    views = [
        KeyframeView(v.index, v.depth_m, new_masks.get(v.index, v.mask), v.T_reference_keyframe, v.name)
        for v in result.views
    ]
    cfg = result.config if head_direction is None else replace(result.config, head_direction=head_direction)
    out = MeasureResult(
        Measurements(),
        cfg,
        result.reconstruction,
        new_masks,
        result.mask_names,
        "edited" if masks else result.mask_source,
        views,
        result.intrinsics,
        timings_s={k: v for k, v in result.timings_s.items() if k == "segmentation"},
        segmentation={i: c for i, c in result.segmentation.items() if not masks or i not in masks},
        model_name=result.model_name,
    )
    reuse = result.transfer if not masks else None
    return _finish(
        _measure_into(out, head_direction=head_direction, bed_rank=bed_rank, bed_face=bed_face, transfer=reuse), t0
    )
