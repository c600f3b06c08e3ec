"""The quality of a measurement: which numbers each rule vouches against, the tolerance each number is held
to, and the rules themselves as a table (:data:`QUALITY_RULES`) that :func:`apply_quality_rules` evaluates in
order.

Each rule is a record: where it applies, the status it lowers to, the reason (the words the report shows) and
the numbers it lowers (None: every number).  A rule with ``each`` is asked once per number that gives.  The
rules only read a :class:`QualityFacts`, built by :func:`woundview.measure.wound.measure_wound` from the
geometry, its 1σ terms and the capture's diagnostics; the measured decisions behind the thresholds are in
docs/measurements.md ("Quality rules").
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..types import MEASUREMENT_KEYS, Quality, QualityStatus
from .config import MeasurementConfig
from .geometry import Geometry
from .uncertainty import HIDDEN_RELIEF_SIGMA_FRACTION

if TYPE_CHECKING:
    from ..transfer import TransferResult

# Which numbers each quality rule vouches against (``Quality.downgrade(..., keys=...)``; None = every number).
#: the numbers measured from the skin cap down, or from the bed's thickness: what surface noise alone can fake
DEPTH_KEYS = ("max_depth_mm", "mean_depth_mm", "volume_mm3", "box_depth_mm")
#: the numbers that need the skin cap (depth below it, volume under it); box depth is the bed's own thickness
CAP_KEYS = ("max_depth_mm", "mean_depth_mm", "volume_mm3")
#: the numbers of the bed's inside (a skin hole in the bed changes these; the outer outline's do not)
BED_INSIDE_KEYS = ("area_mm2", "max_depth_mm", "mean_depth_mm", "volume_mm3", "box_depth_mm")
#: the clinical extents along the head-to-toe direction and across it
CLINICAL_EXTENT_KEYS = ("length_mm", "width_mm")
#: the numbers that must never be reported ok when wrong (issue 11): held to 2σ within tolerance
STRICT_KEYS = ("area_mm2", "length_mm", "width_mm", "max_depth_mm")
#: the numbers held to "2σ within tolerance" (and the box depth, where it is taken from the smoothed floor);
#: why each: docs/measurements.md, "Measurement parameters and constants"
TOLERANCE_RULE_KEYS = (
    "area_mm2",
    "perimeter_mm",
    "length_mm",
    "width_mm",
    "volume_mm3",
    "max_depth_mm",
    "box_length_mm",
    "box_width_mm",
)
#: of these, the ones held to their whole 1σ (the others to the surface model's terms and a model mask's edge
#: term): those whose own σ, or whose jackknife, is most of their spread
WHOLE_SIGMA_RULE_KEYS = (
    "max_depth_mm",
    "perimeter_mm",
    "box_length_mm",
    "box_width_mm",
    "length_mm",
    "width_mm",
    "box_depth_mm",
)
#: steep walls: the surface rounds them off, which moves every number but the rim's length
STEEP_WALL_KEYS = tuple(k for k in MEASUREMENT_KEYS if k != "perimeter_mm")


def number_tolerance(key: str, vals: dict) -> float | None:
    """The tolerance a number is held to (issue 11), from the measured values (mm, mm², mm³)."""
    if key == "area_mm2":
        return max(0.02 * vals["area_mm2"], 0.25 * vals["perimeter_mm"])
    if key == "perimeter_mm":
        return 0.03 * vals["perimeter_mm"]
    if key in ("length_mm", "width_mm"):
        return 1.5
    if key == "max_depth_mm":
        return 0.5
    if key == "volume_mm3":
        return max(0.05 * vals["volume_mm3"], 0.1 * vals["area_mm2"])
    if key.startswith("box_"):
        return 1.0
    return None


@dataclass(frozen=True)
class QualityFacts:
    """What the quality rules read (mm, mm², mm³ in the dicts; metres elsewhere)."""

    g: Geometry
    config: MeasurementConfig
    reconstructed: bool
    bspline_surface: bool
    fit_residual_m: float | None
    transfer: TransferResult | None
    subsets_tried: int  # leave-one-keyframe-out re-measures (0: no jackknife)
    subsets_lost: int  # of them, those that lost the bed
    limit_m: float  # the depth's detection limit
    detected: bool  # the deepest vertex is past it
    undetectable: tuple[str, ...]  # the numbers an undetected depth leaves unvouched
    narrow: bool  # the bed is narrower than config.narrow_bed_m
    hidden_mm2: float  # the 1σ of the area an undetected depth may hide
    coverage: float | None  # the bed's vertices with depth readings nearby (None without votes)
    model: dict[str, float]  # the surface model's 1σ terms
    seg: dict[str, float]  # the model mask's edge terms
    unc: dict[str, float]  # the whole 1σ
    box_depth_corrected: bool  # the box depth is taken from the smoothed floor

    @property
    def vals(self) -> dict[str, float]:
        return self.g.values_mm

    @property
    def rule_keys(self) -> tuple[str, ...]:
        """The numbers held to their tolerance (reconstructed surfaces only)."""
        if not self.reconstructed:
            return ()
        return TOLERANCE_RULE_KEYS + (("box_depth_mm",) if self.box_depth_corrected else ())

    def area_hidden_relief(self) -> bool:
        """The area's model 2σ exceeds its tolerance, and the depth the surface cannot see (HIDDEN_RELIEF_*)
        is the model's largest share."""
        m_area = self.model.get("area_mm2", 0.0)
        return bool(
            self.hidden_mm2 > 0
            and 2.0 * m_area > number_tolerance("area_mm2", self.vals)
            and self.hidden_mm2 >= np.sqrt(max(m_area**2 - self.hidden_mm2**2, 0.0))
        )

    def tolerance_breach(self, k: str) -> str | None:
        """How number ``k`` fails the tolerance it is held to: "model" (the surface model's 2σ), "edge" (with a
        model mask's edge), "whole" (its whole 2σ, WHOLE_SIGMA_RULE_KEYS), or None."""
        t = number_tolerance(k, self.vals)
        if t is None or (k == "area_mm2" and self.area_hidden_relief()):
            return None
        judged = float(np.hypot(self.model.get(k, 0.0), self.seg.get(k, 0.0)))
        if k not in WHOLE_SIGMA_RULE_KEYS and 2.0 * judged > t:  # (the whole 1σ holds the model's)
            return "model" if 2.0 * self.model.get(k, 0.0) > t else "edge"
        if k in WHOLE_SIGMA_RULE_KEYS and 2.0 * self.unc[k] > t:
            return "whole"
        return None

    def held_out(self) -> set[str]:
        """The numbers a tolerance rule does not vouch for."""
        out = {"area_mm2"} if self.area_hidden_relief() else set()
        return out | {k for k in self.rule_keys if self.tolerance_breach(k) is not None}


Keys = tuple[str, ...] | None


@dataclass(frozen=True)
class QualityRule:
    """Where ``applies``, lower the numbers ``keys`` (None: every number) to ``status`` for ``reason``.

    ``each``: the numbers the rule is asked about one by one (``applies``, ``reason`` and a callable ``keys``
    then get the number; otherwise None).
    """

    name: str
    applies: Callable[[QualityFacts, str | None], bool]
    reason: Callable[[QualityFacts, str | None], str]
    keys: Keys | Callable[[QualityFacts, str | None], Keys] = None
    status: QualityStatus = "low_confidence"
    each: Callable[[QualityFacts], Sequence[str]] | None = None


def apply_quality_rules(q: Quality, facts: QualityFacts, rules: Sequence[QualityRule] | None = None) -> None:
    """Downgrade ``q`` by every rule that applies, in the table's order (the reasons keep that order)."""
    for rule in QUALITY_RULES if rules is None else rules:
        for key in rule.each(facts) if rule.each is not None else (None,):
            if rule.applies(facts, key):
                keys = rule.keys(facts, key) if callable(rule.keys) else rule.keys
                q.downgrade(rule.status, rule.reason(facts, key), keys=keys)


def _no_depth_reason(f: QualityFacts, _k: str | None) -> str:
    named = (
        "max depth, mean depth, volume and box depth"
        if "box_depth_mm" in f.undetectable
        else "max depth, mean depth and volume"
    )
    return (
        f"no measurable depth: the deepest point ({f.g.deepest_vertex_m * 1e3:.2f} mm) is below the "
        f"detection limit ({f.limit_m * 1e3:.2f} mm, the surface noise's reach); {named} cannot "
        f"be told from a flat bed's"
    )


def _turn(f: QualityFacts, k: str) -> float:
    return f.g.skin_turn_rad[CLINICAL_EXTENT_KEYS.index(k)]


def _worst_agreement(f: QualityFacts) -> str:
    d = f.transfer.diagnostics
    worst = min((x for x in d.keyframes if x.agreement_iou is not None), key=lambda x: x.agreement_iou)
    return (
        f"masks disagree between keyframes (keyframe {worst.index} overlaps the consensus by "
        f"{100 * d.min_agreement:.0f} %)"
    )


def _hidden_relief_reason(f: QualityFacts, _k: str | None) -> str:
    vals, hidden = f.vals, f.hidden_mm2
    m_area = f.model.get("area_mm2", 0.0)
    return (
        f"area_mm2: the bed's depth is below the detection limit "
        f"({f.limit_m * 1e3:.2f} mm), and a bed {vals['box_length_mm']:.1f} × "
        f"{vals['box_width_mm']:.1f} mm that deep has up to "
        f"{100 * hidden / max(HIDDEN_RELIEF_SIGMA_FRACTION * vals['area_mm2'], 1e-12):.0f} % more "
        f"surface than a flat one: its area is uncertain (the surface model's 2σ {2.0 * m_area:.2f}, "
        f"{2.0 * hidden:.2f} of it this, against the tolerance {number_tolerance('area_mm2', vals):.2f})"
    )


def _tolerance_reason(f: QualityFacts, k: str) -> str:
    t = number_tolerance(k, f.vals)
    breach = f.tolerance_breach(k)
    if breach == "model":
        return (
            f"{k}: the surface model's 2σ ({2.0 * f.model[k]:.2f}: steep walls "
            f"rounded, the rim, the outline's offset, head axis, the floor's size) exceeds the "
            f"tolerance it is held to ({t:.2f})"
        )
    if breach == "edge":
        judged = float(np.hypot(f.model.get(k, 0.0), f.seg.get(k, 0.0)))
        return (
            f"{k}: the segmentation mask's edge could move it by more than its "
            f"tolerance (2σ of the surface model and the mask's edge {2.0 * judged:.2f}, of which the "
            f"edge {2.0 * f.seg[k]:.2f}, against {t:.2f})"
        )
    return f"{k}: its 2σ ({2.0 * f.unc[k]:.2f}) exceeds the tolerance it is held to ({t:.2f})" + (
        " (the skin's level over the wound or the floor's roughness)" if k in ("max_depth_mm", "box_depth_mm") else ""
    )


def _cap_uncertain(f: QualityFacts) -> bool:
    return not np.isfinite(f.g.cap.residual_rms_m) or f.g.cap.ring_coverage < f.config.ring_coverage_limit


#: the rules, in the order their reasons are listed
QUALITY_RULES: tuple[QualityRule, ...] = (
    # every number: the bed itself hangs on one keyframe
    QualityRule(
        "jackknife_lost_bed",
        lambda f, _k: f.subsets_lost > 0,
        lambda f, _k: f"leaving out one keyframe loses the wound bed in {f.subsets_lost} of {f.subsets_tried} cases",
    ),
    # the depths, the volume and the box's thickness: noise alone reads them; the outline is fine
    QualityRule("no_measurable_depth", lambda f, _k: not f.detected, _no_depth_reason, lambda f, _k: f.undetectable),
    QualityRule(
        "skin_turn",
        lambda f, k: f.reconstructed and _turn(f, k) > f.config.max_skin_turn_rad,
        lambda f, k: (
            f"the skin curves by {np.degrees(_turn(f, k)):.0f}° across the wound's "
            f"{k.removesuffix('_mm')} (more than {np.degrees(f.config.max_skin_turn_rad):.0f}°: a wound "
            f"wrapped round a limb): its extent along the skin is uncertain"
        ),
        lambda f, k: (k,),
        each=lambda f: CLINICAL_EXTENT_KEYS,
    ),
    # too few of the B-spline's knot spacings across to follow the walls (MeasurementConfig.narrow_bed_m)
    QualityRule(
        "narrow_bed",
        lambda f, _k: f.reconstructed and f.bspline_surface and f.detected and f.narrow,
        lambda f, _k: (
            f"the wound bed is only {f.vals['box_width_mm']:.1f} mm across, fewer than "
            f"{f.config.narrow_bed_m * 1e3:g} mm (four of the surface's 2 mm knot spacings): the smooth "
            f"surface cannot follow its walls, so its area (the walls' surface), depths and volume are "
            f"uncertain"
        ),
        ("area_mm2",) + DEPTH_KEYS,
    ),
    # every number: which bed is the wound?
    QualityRule(
        "similar_beds",
        lambda f, _k: bool(f.g.bed.others_m2) and f.g.bed.others_m2[0] >= f.config.similar_bed_ratio * f.g.bed.area_m2,
        lambda f, _k: (
            f"several wound beds of similar size ({len(f.g.bed.others_m2) + 1} regions; the next "
            f"is {100 * f.g.bed.others_m2[0] / f.g.bed.area_m2:.0f} % of the measured one)"
        ),
    ),
    # rounded walls move all but the rim's length
    QualityRule(
        "steep_walls",
        lambda f, _k: f.g.steep_fraction > f.config.steep_wall_limit,
        lambda f, _k: (
            f"steep wound walls ({100 * f.g.steep_fraction:.0f} % of the bed is steeper "
            f"than {f.config.steep_wall_deg:g}°): the surface model rounds them off, so area, depth and "
            f"volume read low"
        ),
        STEEP_WALL_KEYS,
    ),
    # every number: the wound may go on past the surface
    QualityRule(
        "mesh_border",
        lambda f, _k: f.g.boundary.touches_mesh_border,
        lambda f, _k: "the wound reaches the edge of the reconstructed surface",
    ),
    # the inside's numbers (skin or missed wound in the hole); the outer outline's are whole
    QualityRule(
        "open_holes",
        lambda f, _k: bool(f.g.bed.open_holes),
        lambda f, _k: f"the wound bed has {f.g.bed.open_holes} large hole(s) of skin inside it",
        BED_INSIDE_KEYS,
    ),
    # only length and width use the head direction
    QualityRule(
        "head_off_skin",
        lambda f, _k: f.g.head_on_plane < 0.3,
        lambda f, _k: (
            "the head direction is nearly perpendicular to the skin; length and "
            "width follow the boundary's principal axis instead"
        ),
        CLINICAL_EXTENT_KEYS,
    ),
    # the skin cap: the depths below it and the volume under it (area, perimeter and box are taken on the
    # mesh; length and width follow the cap's slope only to second order)
    QualityRule(
        "little_skin",
        lambda f, _k: _cap_uncertain(f),
        lambda f, _k: (
            f"little skin visible around the wound ({100 * f.g.cap.ring_coverage:.0f} % of "
            f"the directions): depth and volume are uncertain"
        ),
        CAP_KEYS,
    ),
    QualityRule(
        "irregular_skin",
        lambda f, _k: not _cap_uncertain(f) and f.g.cap.residual_rms_m > f.config.cap_residual_limit_m,
        lambda f, _k: (
            f"the skin around the wound is irregular (cap fit residual {f.g.cap.residual_rms_m * 1e3:.2f} mm)"
        ),
        CAP_KEYS,
    ),
    # every number: a noisy surface
    QualityRule(
        "fit_residual",
        lambda f, _k: f.fit_residual_m is not None and f.fit_residual_m > f.config.fit_residual_limit_m,
        lambda f, _k: f"surface-fit residual high ({f.fit_residual_m * 1e3:.2f} mm)",
    ),
    # every number: part of the wound may be unseen
    QualityRule(
        "border_cut",
        lambda f, _k: f.transfer is not None and bool(f.transfer.diagnostics.border_cut),
        lambda f, _k: (
            f"wound cut by the image border in keyframe(s) {', '.join(map(str, f.transfer.diagnostics.border_cut))}"
        ),
    ),
    # every number: the outline itself is in doubt
    QualityRule(
        "masks_disagree",
        lambda f, _k: (
            f.transfer is not None
            and f.transfer.diagnostics.min_agreement is not None
            and f.transfer.diagnostics.min_agreement < f.config.agreement_limit
        ),
        lambda f, _k: _worst_agreement(f),
    ),
    # every number: the bed's surface is partly interpolated
    QualityRule(
        "depth_coverage",
        lambda f, _k: f.coverage is not None and f.coverage < f.config.coverage_limit,
        lambda f, _k: (
            f"little depth coverage on the wound bed ({100 * f.coverage:.0f} % of it has depth readings nearby)"
        ),
    ),
    # a number is vouched for only when what the surface model and the head axis may add (2σ of the model
    # terms, with a model mask's edge term) lies within the tolerance it is held to; the noise terms were
    # judged by the rules above
    QualityRule("hidden_relief", lambda f, _k: f.area_hidden_relief(), _hidden_relief_reason, ("area_mm2",)),
    # the model mask's edge doubt (empty for given masks) is judged with the model terms: an area the mask's
    # outline could move past its tolerance is not vouched for (issue 12, docs/segmentation.md §16)
    QualityRule(
        "tolerance",
        lambda f, k: f.tolerance_breach(k) is not None,
        _tolerance_reason,
        lambda f, k: (k,),
        each=lambda f: f.rule_keys,
    ),
    # the box's thickness reaches down to the same deepest point
    QualityRule(
        "box_depth_follows_max_depth",
        lambda f, _k: not f.box_depth_corrected and "max_depth_mm" in f.held_out(),
        lambda f, _k: "the box's depth reaches down to the deepest point, whose maximum depth is not vouched for",
        ("box_depth_mm",),
    ),
)
