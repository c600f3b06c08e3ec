"""The healing trend of one wound: area, depth and volume over visits, and the published rules.

Percentage area reduction (PAR) from the first usable visit::

    PAR_t = 100 · (A_0 − A_t) / A_0

Rules (``../shared/docs/clinical.md``): PAR ≥ 50 % at 4 weeks (Sheehan 2003,
Coerper 2009) and PAR ≥ 90 % at 8 weeks (Warriner 2011).  A rule is judged at
the visit closest to day 28 (resp. 56) within ±7 days of it.

Measurement error.  Each measurement carries its smallest detectable change
``area_sdc_mm2`` (SDC = 1.96·√2·SEM, the change two repeats of *that*
measurement must exceed to be real) and a 1σ ``uncertainty``.  For the change
between two measurements the threshold is

    SDC_Δ = √((SDC_0² + SDC_t²) / 2)          (both SDCs known)
    SDC_Δ = 1.96 · √(σ_0² + σ_t²)             (else, from the 1σ uncertainties)

which reduces to the SDC itself when both are equal.  A change
``|A_0 − A_t| ≤ SDC_Δ`` is reported as "no detectable change", and the PAR
interval ``100 · (A_0 − A_t ± SDC_Δ) / A_0`` decides a rule: flagged
(``not_met``) only when the whole interval lies below the target, ``met`` when
it lies at or above it, ``indeterminate`` when the target is inside it.
Rejected measurements never enter the trend; low-confidence ones do, marked.  Each visit is judged on
its area's own status (``quality.by_measure.area_mm2``; the overall status in older documents), so a
superficial wound's "no measurable depth" does not mark its area.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from datetime import datetime
from typing import Any

#: (name, week, target PAR %) of the published rules
RULES = (
    ("par_50_at_4_weeks", 4, 50.0),
    ("par_90_at_8_weeks", 8, 90.0),
)
WINDOW_DAYS = 7.0
Z95 = 1.96


@dataclass
class HistoryPoint:
    visit_id: int | None
    visited_at: datetime | None
    measurement_id: int | None
    version: int
    quality_status: str
    quality_reasons: list[str]
    area_mm2: float | None
    area_u_mm2: float | None
    area_sdc_mm2: float | None
    max_depth_mm: float | None
    max_depth_u_mm: float | None
    volume_mm3: float | None
    volume_u_mm3: float | None
    length_mm: float | None = None
    width_mm: float | None = None
    days: float | None = None  # since the baseline visit
    par_pct: float | None = None
    par_low_pct: float | None = None
    par_high_pct: float | None = None
    change: str | None = None  # "reduced" | "increased" | "no detectable change" | None (baseline/unusable)
    area_status: str | None = None  # area_mm2's own status (quality.by_measure); None: the overall one

    @property
    def area_quality(self) -> str:
        """The status of this visit's area: its own where recorded, else the overall one (older files)."""
        return self.area_status or self.quality_status

    @property
    def usable(self) -> bool:
        # the trend is of the area: a visit counts on its area's own status (a depth-only doubt does not mark it)
        return self.area_quality != "rejected" and self.area_mm2 is not None


@dataclass
class RuleResult:
    name: str
    week: int
    target_pct: float
    status: str  # met | not_met | indeterminate | not_assessed
    visit_id: int | None = None
    days: float | None = None
    par_pct: float | None = None
    par_low_pct: float | None = None
    par_high_pct: float | None = None
    message: str = ""


@dataclass
class WoundHistory:
    wound_id: int | None
    points: list[HistoryPoint] = field(default_factory=list)
    baseline_visit_id: int | None = None
    rules: list[RuleResult] = field(default_factory=list)

    @property
    def flags(self) -> list[str]:
        """Names of the rules the wound confidently fails (the warnings to show)."""
        return [r.name for r in self.rules if r.status == "not_met"]

    def to_dict(self) -> dict[str, Any]:
        def conv(o):
            d = asdict(o)
            for k, v in d.items():
                if isinstance(v, datetime):
                    d[k] = v.isoformat()
            return d

        return {
            "wound_id": self.wound_id,
            "baseline_visit_id": self.baseline_visit_id,
            "points": [conv(p) for p in self.points],
            "rules": [conv(r) for r in self.rules],
            "flags": self.flags,
        }


def change_threshold_mm2(sdc0: float | None, sdc1: float | None, u0: float | None, u1: float | None) -> float:
    """The smallest detectable change between two area measurements (see the module docstring)."""
    if sdc0 is not None and sdc1 is not None:
        return math.sqrt((sdc0**2 + sdc1**2) / 2.0)
    if sdc0 is not None or sdc1 is not None:
        s = sdc0 if sdc0 is not None else sdc1
        return float(s)
    if u0 is not None and u1 is not None:
        return Z95 * math.sqrt(u0**2 + u1**2)
    return 0.0  # nothing known about the error: the number alone decides


def compute_history(points: Iterable[HistoryPoint], wound_id: int | None = None) -> WoundHistory:
    """Fill PAR, change and rule results into ``points`` (one per visit, in time order)."""
    pts = sorted(points, key=lambda p: (p.visited_at or datetime.min, p.visit_id or 0))
    hist = WoundHistory(wound_id, pts)
    base = next((p for p in pts if p.usable and p.area_mm2 > 0), None)
    if base is None:
        hist.rules = [
            RuleResult(n, w, t, "not_assessed", message="no usable baseline measurement") for n, w, t in RULES
        ]
        return hist
    hist.baseline_visit_id = base.visit_id
    a0 = base.area_mm2
    for p in pts:
        if p.visited_at is not None and base.visited_at is not None:
            p.days = (p.visited_at - base.visited_at).total_seconds() / 86400.0
        if not p.usable or p is base:
            if p is base:
                p.par_pct = p.par_low_pct = p.par_high_pct = 0.0
            continue
        delta = a0 - p.area_mm2
        thr = change_threshold_mm2(base.area_sdc_mm2, p.area_sdc_mm2, base.area_u_mm2, p.area_u_mm2)
        p.par_pct = 100.0 * delta / a0
        p.par_low_pct = 100.0 * (delta - thr) / a0
        p.par_high_pct = 100.0 * (delta + thr) / a0
        if abs(delta) <= thr:
            p.change = "no detectable change"
        else:
            p.change = "reduced" if delta > 0 else "increased"
    for name, week, target in RULES:
        hist.rules.append(_judge(pts, base, name, week, target))
    return hist


def _judge(pts: list[HistoryPoint], base: HistoryPoint, name: str, week: int, target: float) -> RuleResult:
    day = 7.0 * week
    candidates = [
        p for p in pts if p is not base and p.usable and p.days is not None and abs(p.days - day) <= WINDOW_DAYS
    ]
    if not candidates:
        return RuleResult(
            name,
            week,
            target,
            "not_assessed",
            message=f"no usable visit {day - WINDOW_DAYS:.0f}–{day + WINDOW_DAYS:.0f} days after the first",
        )
    p = min(candidates, key=lambda c: (abs(c.days - day), c.days))
    r = RuleResult(name, week, target, "", p.visit_id, p.days, p.par_pct, p.par_low_pct, p.par_high_pct)
    span = f"{p.par_pct:.0f} % (detectable range {p.par_low_pct:.0f} to {p.par_high_pct:.0f} %)"
    if p.par_high_pct < target:
        r.status = "not_met"
        r.message = f"area reduction {span} at day {p.days:.0f}: below the {target:.0f} % expected by week {week}"
    elif p.par_low_pct >= target:
        r.status = "met"
        r.message = f"area reduction {span} at day {p.days:.0f}: at least {target:.0f} % by week {week}"
    else:
        r.status = "indeterminate"
        r.message = (
            f"area reduction {span} at day {p.days:.0f}: {target:.0f} % is within the smallest detectable change"
        )
    if p.area_quality == "low_confidence":
        r.message += " (low-confidence area)"
    return r
