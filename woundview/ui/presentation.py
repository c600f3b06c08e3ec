"""What the app says, in text: the result's table and verdict, the status line, the hints, the history, the
versions side by side, the tap mode and the sign-in line — strings only (HTML and markdown), drawn by
:mod:`woundview.ui.app`.  Nothing here imports viser, so every word is tested without a browser."""

from __future__ import annotations

import html
import re
from typing import Any

import numpy as np

from ..records.identifiers import identifier_problem
from ..types import MEASUREMENT_KEYS, STATUS_WORDS, worse_status
from .controller import AppController, ResultView
from .words import plain_reason, viewer_message

STAGE_TEXT = {
    "live": ("ok", "Live"),
    "waiting": ("busy", "Capture starting"),
    "capturing": ("busy", "Capturing"),
    "processing": ("busy", "Measuring"),
    "result": ("ok", "Result"),
    "failed": ("failed", "Not measured"),
}

ROWS = [  # (label, key, unit, scale from the mm-based value)
    ("Area", "area_mm2", "cm²", 0.01),
    ("Area", "area_mm2", "mm²", 1.0),
    ("Perimeter", "perimeter_mm", "mm", 1.0),
    ("Length", "length_mm", "mm", 1.0),
    ("Width", "width_mm", "mm", 1.0),
    ("Depth (max)", "max_depth_mm", "mm", 1.0),
    ("Depth (mean)", "mean_depth_mm", "mm", 1.0),
    ("Volume", "volume_mm3", "cm³", 0.001),
]


def fmt(v: float | None, u: float | None, scale: float, digits: int) -> str:
    if v is None:
        return "—"
    s = f"{v * scale:.{digits}f}"
    if u is not None:
        step = 10.0**-digits
        # "± 0.0" would read as a number known exactly; below the display step, say so
        s += f" ± <{step:.{digits}f}" if u * scale < step / 2 else f" ± {u * scale:.{digits}f}"
    return s


def row_digits(unit: str) -> int:
    """The decimals a table row shows its number with: 2 in cm² and cm³, none in mm², else 1."""
    return 2 if unit in ("cm²", "cm³") else (0 if unit == "mm²" else 1)


def lwd_text(length_mm: float | None, width_mm: float | None, depth_mm: float | None) -> str:
    """The L × W × D row's value in cm ("—" without a length and a width; a missing depth reads 0.0)."""
    if length_mm is None or width_mm is None:
        return "—"
    depth = depth_mm if depth_mm is not None else 0.0
    return f"{length_mm / 10:.1f} × {width_mm / 10:.1f} × {depth / 10:.1f} cm"


#: the numbers of the two combined rows, as their letters
_LWD_KEYS = (("L", "length_mm"), ("W", "width_mm"), ("D", "max_depth_mm"))

_BOX_KEYS = (("L", "box_length_mm"), ("W", "box_width_mm"), ("D", "box_depth_mm"))


def reason_head(reason: str, limit: int = 60) -> str:
    """A reason's rule, without its figures: the text before the first ':', ';' or ' (' (e.g. "no measurable
    depth"), at most ``limit`` characters."""
    head = re.split(r":|;| \(", reason, maxsplit=1)[0].strip()
    if head in KEY_NAMES:  # a rule named by the number it holds (the tolerance rule): say what it means
        head = "may be off by more than its tolerance"
    return head if len(head) <= limit else head[: limit - 1].rstrip() + "…"


#: each number's short name, for a reason's scope in the list above the table
KEY_NAMES = {
    "area_mm2": "area",
    "perimeter_mm": "perimeter",
    "length_mm": "length",
    "width_mm": "width",
    "max_depth_mm": "max depth",
    "mean_depth_mm": "mean depth",
    "volume_mm3": "volume",
    "box_length_mm": "box L",
    "box_width_mm": "box W",
    "box_depth_mm": "box D",
}


def reason_scopes(q) -> dict[str, tuple[str, ...]]:
    """Each reason of the overall list → the numbers it lowered (keys of :data:`MEASUREMENT_KEYS`)."""
    return {r: tuple(k for k in MEASUREMENT_KEYS if r in q.reasons_of(k)) for r in q.reasons}


def general_reasons(q) -> list[str]:
    """The reasons said once, above the table, and not on each row: those that lower more numbers than they
    spare (every number, or all but a few: "the segmentation model is unsure of the wound's edge" lowers all
    but the max depth).  A reason of a few numbers (a flat wound's "no measurable depth") is noted on their rows."""
    return [r for r, keys in reason_scopes(q).items() if 2 * len(keys) > len(MEASUREMENT_KEYS)]


def scope_text(keys: tuple[str, ...]) -> str:
    """Which numbers a reason lowered, in words: "every number", "every number but max depth", "max depth, …"."""
    spared = [n for k, n in KEY_NAMES.items() if k not in keys]  # in the table's order
    if not spared:
        return "every number"
    if 2 * len(keys) > len(MEASUREMENT_KEYS):
        return "every number but " + ", ".join(spared)
    return ", ".join(n for k, n in KEY_NAMES.items() if k in keys) if keys else "no number on its own"


def row_quality(
    q, keys: tuple[tuple[str, str], ...], overall: list[str], general: tuple[str, ...] | list[str] = ()
) -> tuple[str, str, list[int]]:
    """(worst status, note, general references) of one table row showing the numbers ``keys`` ((letter, key)
    pairs; one pair for a plain row).

    The note is empty for a row whose numbers are all ok, and for one lowered only by ``general`` reasons
    (said once above the table; the row is tinted and refers to them by their numbers in the list, the
    third item).  Otherwise it says the status, the rule of each other reason and its number in the list
    above the table, and — when the row's numbers differ — which of them (the L × W × D row of a flat
    wound: "D: Low confidence — no measurable depth [1]")."""

    def one(k: str) -> str:
        st = q.status_of(k)
        rs = [r for r in q.reasons_of(k) if r not in general]
        if st == "ok" or (not rs and q.reasons_of(k)):  # ok, or lowered only by reasons said once above
            return ""
        parts = [f"{reason_head(r)} [{overall.index(r) + 1}]" if r in overall else reason_head(r) for r in rs]
        return STATUS_WORDS[st] + (" — " + "; ".join(parts) if parts else "")

    worst = "ok"
    for _, k in keys:
        worst = worse_status(worst, q.status_of(k))
    if worst == "ok":
        return "ok", "", []
    refs = sorted({overall.index(r) + 1 for _, k in keys for r in q.reasons_of(k) if r in general})
    texts = [one(k) for _, k in keys]
    if not any(texts):
        return worst, "", refs
    if len(set(texts)) == 1:
        return worst, texts[0], refs
    groups: dict[str, list[str]] = {}
    for (letter, _), t in zip(keys, texts):
        groups.setdefault(t, []).append(letter)
    return worst, " · ".join(f"{', '.join(letters)}: {t}" for t, letters in groups.items() if t), refs


def measurement_html(rv: ResultView, version_label: str, processing_s: float | None) -> str:
    """The result panel: the overall verdict with its reasons in plain words (numbered, each with the numbers
    it lowered), one row per number — the clinical L × W × D first — then a "Details" toggle holding the
    pipeline's own reasons (figures, thresholds, keyframes) and the reference method's box.

    A row whose own status is not ok (``quality.by_measure``) is tinted; a reason that lowers most numbers
    (:func:`general_reasons`) is said once, in the list, and its rows refer to it by number (the label's
    ``data-refs``, drawn by the style sheet); any other reason is noted below each row it lowered, by its rule.
    An ok row carries no mark.  A rejected result has no numbers and no notes."""
    m = rv.measurements
    q = m.quality
    rejected = q.status == "rejected"
    general = [] if rejected else general_reasons(q)
    scopes = reason_scopes(q)
    reasons = "".join(
        f"<li>{html.escape(plain_reason(r))}"
        + ("" if rejected else f" <span class='scope'>— {html.escape(scope_text(scopes[r]))}</span>")
        + "</li>"
        for r in q.reasons
    )
    details = "".join(f"<li>{html.escape(r)}</li>" for r in q.reasons)
    status_word = "Rejected — retake" if rejected else STATUS_WORDS[q.status]
    unc = m.uncertainty or {}
    rows: list[str] = []
    box_rows: list[str] = []

    def row(label: str, value: str, keys: tuple[tuple[str, str], ...], into: list[str]) -> None:
        st, note, refs = row_quality(q, keys, q.reasons, general) if not rejected else ("rejected", "", [])
        names = " ".join(k for _, k in keys)
        ref = f" data-refs='{','.join(map(str, refs))}'" if refs else ""
        into.append(
            f"<tr class='q-{st}' data-keys='{names}' data-status='{st}'><th{ref}>{label}</th>"
            f"<td class='num'>{value}</td></tr>"
        )
        if note:
            into.append(
                f"<tr class='why q-{st}' data-keys='{names}' data-status='{st}'>"
                f"<td colspan='2'>⚠ {html.escape(note)}</td></tr>"
            )

    # the one L × W × D a nurse charts: length along head-to-toe, width across it, the deepest point
    row("L × W × D", lwd_text(m.length_mm, m.width_mm, m.max_depth_mm), _LWD_KEYS, rows)
    for label, key, unit, scale in ROWS:
        row(f"{label} ({unit})", fmt(getattr(m, key), unc.get(key), scale, row_digits(unit)), (("", key),), rows)
    if m.box_length_mm is not None:  # the reference paper's "dimensions": for comparison, not for the chart
        row(
            "Smallest box around the bed (mm)",
            f"{m.box_length_mm:.1f} × {(m.box_width_mm or 0):.1f} × {(m.box_depth_mm or 0):.1f}",
            _BOX_KEYS,
            box_rows,
        )
    extra = f"<p>Version: {html.escape(version_label)}"
    if processing_s is not None:
        extra += f" · processing {processing_s:.1f} s"
    extra += "</p>"
    more = ""
    if details or box_rows:
        more = (
            "<details class='woundview-details' data-testid='details'><summary>Details</summary>"
            + (f"<p>The rules behind the verdict:</p><ol>{details}</ol>" if details else "")
            + (f"<table data-testid='measurements-box'>{''.join(box_rows)}</table>" if box_rows else "")
            + "</details>"
        )
    return (
        f"<div class='woundview-measure'><div class='woundview-status {q.status}' data-testid='quality'>"
        f"<b>Quality: {status_word}</b>{'<ol>' + reasons + '</ol>' if reasons else ''}</div>"
        f"<table data-testid='measurements'>{''.join(rows)}</table>{extra}{more}</div>"
    )


def preliminary_html(pre: Any) -> str:
    """The numbers of a sweep whose outline is measured, before their 1σ and verdicts (the controller's
    :class:`Preliminary`): every row marked *being checked*, no ± and no ok — a nurse sees the size at once and
    is told not to chart it yet.  Its table is ``measurements-preliminary``; the result's replaces it."""
    v = pre.values
    rows: list[str] = []

    def row(label: str, value: str, keys: tuple[str, ...]) -> None:
        rows.append(
            f"<tr class='q-preliminary' data-keys='{' '.join(keys)}' data-status='preliminary'>"
            f"<th>{label}</th><td class='num'>{value}</td></tr>"
        )

    row(
        "L × W × D",
        lwd_text(v.get("length_mm"), v.get("width_mm"), v.get("max_depth_mm")),
        tuple(k for _, k in _LWD_KEYS),
    )
    for label, key, unit, scale in ROWS:
        row(f"{label} ({unit})", fmt(v.get(key), None, scale, row_digits(unit)), (key,))
    return (
        "<div class='woundview-measure'><div class='woundview-status busy' data-testid='quality' "
        "data-status='preliminary'><b>Quality: being checked…</b><br>These are the outline's numbers. Their "
        "uncertainty and the quality checks follow in a moment — do not chart them yet.</div>"
        f"<table data-testid='measurements-preliminary'>{''.join(rows)}</table>"
        f"<p>Outline measured {pre.after_sweep_s:.1f} s after the sweep</p></div>"
    )


def hints_html(controller: AppController) -> str:
    h = controller.hints
    if h is None:
        return "<ul class='woundview-hints'><li>Waiting for the camera…</li></ul>"
    items = "".join(f"<li class='{'good' if i.ok else 'bad'}'>{html.escape(i.text)}</li>" for i in h.items)
    return f"<ul class='woundview-hints' data-testid='hints'>{items}</ul>"


def status_html(controller: AppController, operator: bool = True) -> str:
    """The status line; a viewer's (``operator=False``) never asks for a tap or a press it cannot make."""
    cls, word = STAGE_TEXT[controller.stage]
    msg, frac = controller.progress
    detail = html.escape(controller.message if operator else viewer_message(controller.message))
    if controller.stage in ("capturing", "processing") and msg:
        detail += f"<br><small>{html.escape(msg)} ({frac * 100:.0f} %)</small>"
    return (
        f"<div class='woundview-status {cls}' data-testid='status' data-stage='{controller.stage}'>"
        f"<b>{word}.</b> {detail}</div>"
    )


RULE_TEXT = {
    "met": "met",
    "not_met": "NOT MET",
    "indeterminate": "not decidable (change within the measurement's uncertainty)",
    "not_assessed": "not assessed (no visit within ±7 days)",
}


def history_markdown(hist, patient: str = "", wound: str = "") -> str:
    """PAR from the first visit and the 4- and 8-week rules (``wound_history`` already allows for the SDC)."""
    pts = [p for p in hist.points if p.usable]
    lines = [f"**Wound {wound} of patient {patient}** — {len(pts)} usable visit(s)."]
    if len(pts) >= 2 and pts[-1].par_pct is not None:
        p = pts[-1]
        rng = ""
        if p.par_low_pct is not None and p.par_high_pct is not None:
            rng = f" (detectable range {p.par_low_pct:.0f} to {p.par_high_pct:.0f} %)"
        lines.append(
            f"Area reduction since the first visit: **{p.par_pct:.0f} %** at day {p.days:.0f}{rng} — {p.change or '—'}."
        )
    rules = []
    for r in hist.rules:
        word = RULE_TEXT.get(r.status, r.status)
        flag = "⚠ " if r.status == "not_met" else ""
        rules.append(
            f"- {flag}≥ {r.target_pct:.0f} % reduction at {r.week} weeks: **{word}**"
            + (f" ({r.par_pct:.0f} % at day {r.days:.0f})" if r.par_pct is not None and r.days is not None else "")
        )
    if rules:
        lines.append("\n".join(rules))
    if hist.flags:
        lines.append(
            "**⚠ Not healing as expected** (a reduction below the published target, beyond the "
            "measurement's uncertainty): review the treatment."
        )
    return "\n\n".join(lines)


def versions_markdown(rows) -> str:
    """The versions of each visit that holds several, side by side (``AppRecords.version_rows``): a re-analysis
    beside the version it re-ran, its area's change against that version's smallest detectable change.

    Laid out for the landscape panel (about 300 px wide) as well as the portrait one: three columns, the
    version's status on its own line under the version; the numbers held together by no-break spaces
    (L × W × D on one line, a change in % on one line), so that a narrow panel wraps the version's words
    instead; the number columns right-aligned, each with a gap on its left (viser's table cells have next to no
    padding: "12.72" ran into "71.5 × 33.4")."""
    if not rows:
        return ""
    nb = "\u00a0"  # a no-break space
    out = [
        "Visits with more than one version — the **current** one is what the trend and exports use; a "
        "re-analysis is kept beside it for comparison."
    ]
    visit = None

    def num(v, fmt):
        return "—" if v is None else format(v, fmt)

    def cell(text: str) -> str:  # raw HTML renders in viser's markdown; "|" would end the cell
        return html.escape(text).replace("|", "&#124;")

    def gap(text: str) -> str:
        return f"<span style='padding-left:0.5em'>{text}</span>"

    for r in rows:
        if r.visit_id != visit:
            visit = r.visit_id
            out.append(
                f"\n**Visit of {r.visited_at}**\n\n| version | {gap('area (cm²)')} | "
                f"{gap(f'L{nb}×{nb}W{nb}×{nb}D (mm)')} |\n|:---|---:|---:|"
            )
        who = f"**{r.version} (current)**: " if r.current else f"{r.version}: "
        if r.pipeline:
            who += f"re-analysis of {r.of_version} · pipeline {r.pipeline[:8]}"
        else:
            who += cell(r.label)
        who += f"<br>_{cell(r.status.replace('_', ' '))}_"
        a = r.values.get("area_mm2")
        area = num(None if a is None else a / 100.0, ".2f")
        if r.pipeline and a is not None and r.base_area_mm2:
            d = a - r.base_area_mm2
            beyond = r.base_sdc_mm2 is not None and abs(d) > r.base_sdc_mm2
            sdc = "" if r.base_sdc_mm2 is None else (", beyond its SDC" if beyond else ", within its SDC")
            area += f" ({100 * d / r.base_area_mm2:+.1f}{nb}%{sdc})"
        lwd = f"{nb}×{nb}".join(num(r.values.get(k), ".1f") for k in ("length_mm", "width_mm", "max_depth_mm"))
        out.append(f"| {who} | {gap(area)} | {gap(lwd)} |")
    return "\n".join(out)


def qr_image(text: str, scale: int = 6) -> np.ndarray:
    """A QR code of ``text`` as an RGB image (black on white, 4-module quiet zone)."""
    import segno

    m = np.array([[bool(c) for c in row] for row in segno.make(text, error="m").matrix], bool)
    m = np.pad(m, 4)
    img = np.where(np.kron(m, np.ones((scale, scale), bool)), 0, 255).astype(np.uint8)
    return np.repeat(img[:, :, None], 3, axis=2)


TAP_WORDS = {
    "off": "**look** (taps do nothing)",
    "add": "**add region** — tap missed wound bed",
    "remove": "**remove region** — tap a wrongly included area",
}

TAP_NAMES = {"off": "look", "add": "add region", "remove": "remove region"}


def tap_mode_text(mode: str, keyframe: int | None = None, zoomed: bool = False) -> str:
    """The "Tap mode" line: what a tap does now, and where (the 3D surface, or keyframe ``keyframe``'s image,
    0-based, while it is shown for tapping, ``zoomed`` in on the wound or whole)."""
    if keyframe is None:
        return f"Tap mode: {TAP_WORDS[mode]} on the 3D surface." if mode != "off" else f"Tap mode: {TAP_WORDS[mode]}."
    return (
        f"Tap mode: **{TAP_NAMES[mode]}** — tapping keyframe {keyframe + 1}'s image"
        + (", zoomed in on the wound." if zoomed else ".")
        + (" Choose Add or Remove region first." if mode == "off" else "")
    )


def version_text(controller: AppController) -> str:
    """Below the numbers: how many versions there are, and why the last correction was not applied."""
    n = len(controller.versions)
    auto = next((v.number for v in controller.versions if v.label == "automatic"), None)
    parts = (
        [f"**{n} version(s)**" + (f"; the automatic one ({auto}) is kept." if auto is not None else ".")]
        if n > 1
        else []
    )
    if controller.correction_note:
        parts.append(f"⚠ **{controller.correction_note}**")
    return "\n\n".join(parts)


NO_RESULT_HTML = "<p data-testid='no-result'>No result yet: capture first.</p>"

CAPTURING_HTML = "<p data-testid='no-result'>Capturing: the numbers appear here as soon as the sweep is measured.</p>"


def sign_in_text(has_records: bool) -> str:
    """The shared line above "Sign in…": never who is signed in (every operator connection sees it)."""
    if not has_records:
        return "No records store: results are saved as session folders."
    return (
        "Signing in unlocks saving results, earlier results, a wound's history and exports, and viewer "
        "links. Each device signs in for itself."
    )


def signed_in_label(username: str, role: str) -> str:
    """The sign-in button's label once signed in: who, and that a press switches the user."""
    return f"Signed in: {username} ({role}) — switch user"


def field_hint(value: str) -> str:
    """The inline hint under an identifier field: "" when ``value`` is accepted, else "⚠ " and the problem in
    words (the records store's own rule, :func:`woundview.records.identifiers.identifier_problem`: issue 14)."""
    problem = identifier_problem(value)
    return "" if problem is None else f"⚠ {problem}"
