"""The orchestrator: :func:`measure_wound` — the geometry, its corrections, the 1σ and the quality."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InputError, MeasurementError
from ..seg_uncertainty import outline_sigma
from ..types import MEASUREMENT_KEYS, Measurements, Mesh, Quality, WoundLabels
from .config import HeadDirection, MeasurementConfig, parse_head_direction
from .corrections import correct_box, correct_box_depth, correct_perimeter, max_depth_size_bias, rim_area_correction
from .geometry import Geometry, measure_geometry, subset_geometry
from .quality import DEPTH_KEYS, QualityFacts, apply_quality_rules
from .topology import MeshTopology
from .uncertainty import (
    BOX_DEPTH_OWN_SIGMA_MM,
    SDC_FACTOR,
    depth_detection_limit,
    hidden_relief_sigma,
    jackknife_sigma,
    max_depth_sigma,
    max_depth_sigma0,
    model_error_sigma,
    propagated_uncertainty,
)

if TYPE_CHECKING:
    from ..transfer import TransferResult


@dataclass
class MeasureOutcome:
    """The result of :func:`measure_wound`: the numbers and the geometry they were taken from."""

    measurements: Measurements
    geometry: Geometry | None
    face_labels: np.ndarray  # the labelling measured (before the bed was chosen)
    subsets: list[dict[str, float] | None] = field(default_factory=list)  # leave-one-keyframe-out values

    @property
    def bed_faces(self) -> np.ndarray | None:
        return None if self.geometry is None else self.geometry.bed.faces

    def boundary_json(self) -> dict:
        if self.geometry is None:
            return {"frame": "reference_camera", "units": "m", "closed": True, "points": []}
        b = self.geometry.boundary
        return {
            "frame": "reference_camera",
            "units": "m",
            "closed": True,
            "points": np.round(b.smoothed_m, 7).tolist(),
            "raw_vertex_indices": b.vertex_loop.tolist(),
            "savgol_window": b.window,
            "savgol_polyorder": b.polyorder,
            "spacing_m": b.spacing_m,
            "perimeter_m": b.perimeter_m,
        }


def measure_wound(
    mesh: Mesh,
    labels: WoundLabels | np.ndarray,
    *,
    head_direction: str | Sequence[float] | HeadDirection = "image-up",
    config: MeasurementConfig = MeasurementConfig(),
    transfer: TransferResult | None = None,
    bed_rank: int = 0,
    bed_face: int | None = None,
    surface_sigma_m: float | None = None,
    fit_residual_m: float | None = None,
    quality: Quality | None = None,
    topology: MeshTopology | None = None,
    reconstructed: bool = False,
    segmentation_edge: dict | None = None,
    on_geometry: Callable[[Geometry], None] | None = None,
    rim_drop_m: float | None = None,
    bspline_surface: bool = False,
) -> MeasureOutcome:
    """Measure the wound bed of a labelled mesh, with a 1σ uncertainty per number and a quality status.

    ``labels`` are :class:`WoundLabels` or a per-face bool array.  With ``transfer`` (a
    :class:`woundview.transfer.TransferResult`) the labels default to its consensus, the uncertainty
    includes the jackknife spread over leave-one-keyframe-out re-transfers, and the masks'
    agreement, border cuts and depth coverage enter the quality.  ``quality`` carries reasons from
    earlier stages (it is copied, then downgraded here).  ``surface_sigma_m`` is the surface noise
    propagated into the depths (default: ``fit_residual_m`` or 0).  ``reconstructed``: the mesh is a
    reconstruction from a capture (the pipeline's), so the 1σ includes the surface model's error terms
    (:func:`model_error_sigma`) and a number is ok only when its spread fits its tolerance.
    ``segmentation_edge``: the model masks' edge band (:func:`woundview.seg_uncertainty.edge_statistics`),
    whose outline offset enters the outline numbers' 1σ (None: given masks, no such term).
    ``on_geometry(g)``: called with the whole bed's :class:`Geometry` as soon as it is measured — its
    ``values_mm`` are the numbers returned — before the jackknife, the 1σ and the quality (the app shows
    outline and area first; ``pipeline.measure.run_measure``'s ``partial``).
    ``rim_drop_m``: the keyframes' raw depth drop just inside the rim (``fusion.rim_steepness``), from
    which a reconstructed surface's area is corrected for the steep rim wall it rounds off
    (:func:`rim_area_correction`; the uncorrected area is kept in ``extra["rim_correction"]``).
    ``bspline_surface``: the surface is the pipeline's B-spline fit, whose errors are correlated over its
    knots (2 mm), so the max depth takes its size correction (:func:`max_depth_size_bias`; calibrated on that
    surface only — white vertex noise averages out under the 1 mm smoothing).
    """
    q = quality.copy() if quality is not None else Quality()
    head = parse_head_direction(head_direction)
    face_labels = labels.face_labels if isinstance(labels, WoundLabels) else np.asarray(labels, bool)
    if face_labels.shape != (mesh.n_faces,):
        raise InputError(f"face labels: expected ({mesh.n_faces},) like the mesh's faces, got {face_labels.shape}")
    topo = topology or MeshTopology(mesh.faces)
    extra: dict[str, Any] = {"head_direction": head.to_dict(), "other_beds": {"count": 0, "areas_mm2": []}}
    if q.status == "rejected":
        return MeasureOutcome(Measurements(quality=q, extra=extra), None, face_labels)
    areas = mesh.face_areas_m2()
    if not reconstructed:  # an exact mesh: its outline vertices are on the edge, its deepest vertex is exact and
        # a free polynomial degree follows its skin exactly (no noise to swing it)
        config = replace(config, box_on_outline=False, max_depth_smoothing_m=0.0, curvature_quartic=False)
    try:
        g = measure_geometry(
            mesh,
            face_labels,
            head,
            topology=topo,
            config=config,
            bed_rank=bed_rank,
            bed_face=bed_face,
            face_areas=areas,
        )
    except MeasurementError as exc:
        q.downgrade("rejected", str(exc))
        return MeasureOutcome(Measurements(quality=q, extra=extra), None, face_labels)
    rim_sigma = 0.0
    if reconstructed:  # the steep rim's lost wall (an exact mesh has none to lose)
        corr, rim_sigma = rim_area_correction(g.values_mm["perimeter_mm"], g.values_mm["max_depth_mm"], rim_drop_m)
        extra["rim_correction"] = {
            "surface_area_mm2": round(g.values_mm["area_mm2"], 4),
            "added_mm2": round(corr, 4),
            "sigma_mm2": round(rim_sigma, 4),
            "rim_drop_mm": None if rim_drop_m is None else round(float(rim_drop_m) * 1e3, 4),
        }
        g.values_mm["area_mm2"] += corr
    depth_bias = 0.0
    if reconstructed and bspline_surface and config.max_depth_smoothing_m > 0:  # a large floor's deepest point
        depth_bias = min(max_depth_size_bias(g.values_mm["area_mm2"]), g.values_mm["max_depth_mm"])
        extra["max_depth_correction"] = {
            "smoothed_max_depth_mm": round(g.values_mm["max_depth_mm"], 4),
            "subtracted_mm": round(depth_bias, 4),
        }
        g.values_mm["max_depth_mm"] -= depth_bias
    box_tips = None
    if reconstructed and config.box_on_outline:  # the box's ends: the tips' loss and the ripple's reach
        before = {k: g.values_mm[k] for k in ("box_length_mm", "box_width_mm")}
        box_tips = correct_box(g.values_mm)
        extra["box_correction"] = {
            k: {
                "surface_mm": round(before[k], 4),
                "added_mm": round(g.values_mm[k] - before[k], 4),
                "tip_loss_mm": round(box_tips[k], 4),
            }
            for k in before
        }
        # the corrected perimeter is the better estimate of the outline's length, so the area's tolerance
        # (0.25 mm × P) and its 1σ terms in P take it; the rim correction above was fitted on the surface's own
        # perimeter and was computed before this line, so it keeps that one
        surface_p = g.values_mm["perimeter_mm"]
        correct_perimeter(g.values_mm, box_tips)
        extra["perimeter_correction"] = {
            "surface_mm": round(surface_p, 4),
            "added_mm": round(g.values_mm["perimeter_mm"] - surface_p, 4),
        }
    box_depth_off = None
    if reconstructed and config.max_depth_smoothing_m > 0:  # the box's bottom is the deepest vertex: its excursion
        surface_bd = g.values_mm["box_depth_mm"]
        box_depth_off = correct_box_depth(g.values_mm, g.deepest_vertex_m, depth_bias)
        extra["box_correction"] = dict(
            extra.get("box_correction") or {},
            box_depth_mm={"surface_mm": round(surface_bd, 4), "added_mm": round(-box_depth_off, 4)},
        )
    vals = g.values_mm
    if on_geometry is not None:
        on_geometry(g)
    sigma_s = surface_sigma_m if surface_sigma_m is not None else (fit_residual_m or 0.0)
    prop = propagated_uncertainty(g, surface_sigma_m=sigma_s)
    if box_depth_off is not None:  # the corrected box depth's bottom is the smoothed floor's: the max depth's 1σ
        # (the cap's level and the floor's roughness) and the outline's placement, not the raw vertices' noise
        # and the box's own top and tilt, which the max depth does not share (BOX_DEPTH_OWN_SIGMA_MM)
        prop["box_depth_mm"] = float(
            np.sqrt(max_depth_sigma(g) ** 2 + g.median_edge_m**2 / 12.0 + (BOX_DEPTH_OWN_SIGMA_MM * 1e-3) ** 2) * 1e3
        )
    subsets: list[dict[str, float] | None] = []
    jack = {k: float("nan") for k in MEASUREMENT_KEYS}
    subsets_tried = subsets_lost = 0
    if transfer is not None and len(transfer.votes.keyframe_indices) >= 3:
        J = len(transfer.votes.keyframe_indices)
        ok_subsets = []
        for j in range(J):
            sub_labels = transfer.votes.labels([i for i in range(J) if i != j]).face_labels
            if np.array_equal(sub_labels, face_labels):  # the same labelling: the same numbers
                subsets.append(dict(vals))
                ok_subsets.append(dict(vals))
                continue
            try:
                sg = subset_geometry(mesh, sub_labels, head, topo, config, g, areas)
            except MeasurementError:
                subsets.append(None)
                continue
            if reconstructed:  # the same correction as the full bed's
                sg.values_mm["area_mm2"] += rim_area_correction(
                    sg.values_mm["perimeter_mm"], sg.values_mm["max_depth_mm"], rim_drop_m
                )[0]
                sub_bias = 0.0
                if bspline_surface and config.max_depth_smoothing_m > 0:
                    sub_bias = min(max_depth_size_bias(sg.values_mm["area_mm2"]), sg.values_mm["max_depth_mm"])
                    sg.values_mm["max_depth_mm"] -= sub_bias
                if box_tips is not None:
                    correct_perimeter(sg.values_mm, correct_box(sg.values_mm))
                if box_depth_off is not None:
                    correct_box_depth(sg.values_mm, sg.deepest_vertex_m, sub_bias)
            subsets.append(sg.values_mm)
            ok_subsets.append(sg.values_mm)
        subsets_tried, subsets_lost = J, J - len(ok_subsets)
        if not subsets_lost:
            jack = jackknife_sigma(vals, ok_subsets)
    # depth detection: a max depth within the surface noise's reach is no depth (the flat phantom read 1.09 mm)
    lim = depth_detection_limit(g, max_depth_sigma0(g, sigma_s), config=config)
    md = g.deepest_vertex_m  # the limit bounds the deepest vertex's noise (the smoothed max depth is lower)
    detected = not (lim["limit_m"] >= 1e-6 and md <= lim["limit_m"])  # a sub-micrometre limit: an exact surface
    hidden = hidden_relief_sigma(vals, lim["limit_m"] * 1e3) if reconstructed and not detected else 0.0
    # too few of the B-spline's knot spacings across to follow the walls (MeasurementConfig.narrow_bed_m)
    narrow = vals["box_width_mm"] < config.narrow_bed_m * 1e3
    # the model terms and the tolerance rule are for reconstructed surfaces (a surface noise is known); an
    # exact mesh (an analytic test surface) keeps the propagated quantisation alone
    model = (
        model_error_sigma(
            g,
            config=config,
            rim_sigma_mm2=rim_sigma,
            depth_bias_mm=depth_bias,
            box_tips=box_tips,
            hidden_relief_mm2=hidden,
        )
        if reconstructed
        else {}
    )
    if box_depth_off is not None and "max_depth_mm" in model:  # the size correction's own 1σ, as the max depth's
        model["box_depth_mm"] = model["max_depth_mm"]
    seg = outline_sigma(vals, segmentation_edge)  # the model mask's unsure edge (empty for given masks)
    unc = {}
    for k in MEASUREMENT_KEYS:
        j = jack[k]
        unc[k] = float(
            np.sqrt(
                prop[k] ** 2 + (0.0 if not np.isfinite(j) else j**2) + model.get(k, 0.0) ** 2 + seg.get(k, 0.0) ** 2
            )
        )
    extra["uncertainty_terms"] = {
        "jackknife": {k: (None if not np.isfinite(v) else round(v, 6)) for k, v in jack.items()},
        "propagated": {k: round(v, 6) for k, v in prop.items()},
        "model": {k: round(v, 6) for k, v in model.items()},
        "segmentation": {k: round(v, 6) for k, v in seg.items()},
        "surface_sigma_mm": round(sigma_s * 1e3, 6),
    }
    # the box's thickness from the smoothed floor of a bed the surface follows (≥ narrow_bed_m across) is the
    # floor's depth to its own 1σ, held to its 1 mm by its own 2σ, whether or not that depth is distinguishable
    # from none (docs/measurements.md, "Quality rules")
    undetectable = DEPTH_KEYS
    if box_depth_off is not None and bspline_surface and not narrow:
        undetectable = tuple(k for k in DEPTH_KEYS if k != "box_depth_mm")
    coverage = _describe(extra, g, lim, detected, undetectable, hidden, transfer, vals)
    facts = QualityFacts(
        g,
        config,
        reconstructed,
        bspline_surface,
        fit_residual_m,
        transfer,
        subsets_tried,
        subsets_lost,
        lim["limit_m"],
        detected,
        undetectable,
        narrow,
        hidden,
        coverage,
        model,
        seg,
        unc,
        box_depth_off is not None,
    )
    apply_quality_rules(q, facts)
    m = Measurements(
        **{k: float(vals[k]) for k in MEASUREMENT_KEYS},
        uncertainty=unc,
        area_sdc_mm2=SDC_FACTOR * unc["area_mm2"],
        quality=q,
        extra=extra,
    )
    return MeasureOutcome(m, g, face_labels, subsets)


def _describe(
    extra: dict[str, Any],
    g: Geometry,
    lim: dict[str, float],
    detected: bool,
    undetectable: tuple[str, ...],
    hidden: float,
    transfer: TransferResult | None,
    vals: dict[str, float],
) -> float | None:
    """Fill ``extra`` with what the bed, its skin cap, the depth's detection and the transfer were → the bed's
    depth coverage (None without the transfer's votes)."""
    others = g.bed.others_m2
    extra["other_beds"] = {"count": len(others), "areas_mm2": [round(a * 1e6, 3) for a in others]}
    extra["bed"] = {
        "rank": g.bed.rank,
        "faces": int(np.count_nonzero(g.bed.faces)),
        "filled_holes": g.bed.filled_holes,
        "open_holes": g.bed.open_holes,
        "boundary_loops": g.boundary.loops,
        "median_edge_mm": round(g.median_edge_m * 1e3, 4),
        "deepest_vertex_mm": round(g.deepest_vertex_m * 1e3, 4),
    }
    deg = "2 with its curvature's own 4th-order term" if g.cap.curvature_quartic else str(g.cap.degree)
    extra["skin_cap"] = {
        "method": f"robust (Tukey) polynomial height field, degree {deg}, over the "
        f"boundary's plane, fitted to the skin ring from {g.cap.ring_gap_m * 1e3:g} mm outside",
        "degree": 2 if g.cap.curvature_quartic else g.cap.degree,
        "curvature_quartic": bool(g.cap.curvature_quartic),
        "ring_gap_mm": round(g.cap.ring_gap_m * 1e3, 3),
        "rim_band_offset_mm": None if g.cap.rim_offset_m is None else round(g.cap.rim_offset_m * 1e3, 4),
        "ring_points": g.cap.ring_points,
        "ring_coverage": round(g.cap.ring_coverage, 3),
        "residual_rms_mm": round(g.cap.residual_rms_m * 1e3, 4) if np.isfinite(g.cap.residual_rms_m) else None,
        "normal_camera": np.round(g.cap.axes[2], 6).tolist(),
        "turn_deg": {
            "length": round(float(np.degrees(g.skin_turn_rad[0])), 3),
            "width": round(float(np.degrees(g.skin_turn_rad[1])), 3),
        },
    }
    extra["depth_detection"] = {
        "detected": detected,
        "limit_mm": round(lim["limit_m"] * 1e3, 4),
        "sigma_term_mm": round(lim["sigma_term_m"] * 1e3, 4),
        "ring_term_mm": round(lim["ring_term_m"] * 1e3, 4),
        "applies_to": list(undetectable),
        "hidden_relief_area_sigma_mm2": round(hidden, 4),
    }
    extra["head_direction"]["on_skin_plane_camera"] = np.round(g.length_axis_m, 6).tolist()
    extra["raw_boundary_length_mm"] = round(g.boundary.raw_length_m * 1e3, 4)
    if g.negative_volume_mm3 > 0.05 * max(vals["volume_mm3"], 1e-9) and g.negative_volume_mm3 > 1.0:
        extra["raised_volume_mm3"] = round(g.negative_volume_mm3, 3)
    extra["bed"]["steep_wall_fraction"] = round(g.steep_fraction, 4)
    coverage = None
    if transfer is not None:
        if transfer.votes is not None:
            _, covered = transfer.votes.vertex_votes()
            coverage = float(covered[g.bed_vertices].mean())
            extra["bed_depth_coverage"] = round(coverage, 4)
        extra["transfer"] = transfer.diagnostics.to_dict()
    return coverage
