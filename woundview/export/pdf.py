"""A one-page PDF report for the patient's chart (fpdf2): who and which wound, the close-up with its outline, the
clinical numbers with their status and ±1σ, the healing trend, the intended-use notice.

The same numbers as the HTML report (and from the same record: a stored visit's *current* version).  The page
uses PDF's built-in Helvetica, so no font file is needed; text is kept to Latin-1 (σ is written "1 SD").
The layout has a fixed height per block and lists are cut to what fits, so the report is always one page.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from .. import __version__
from ..io import atomic_write_bytes
from ..types import STATUS_WORDS
from .closeup import surface_closeup, wound_closeup
from .report import CHART_ROWS, _fmt, _when, camera_text, version_text, wound_text
from .source import ExportError, ExportSource, deidentify

INTENDED_USE = (
    "Intended use: woundview is a measurement aid for research and evaluation. It is not a validated "
    "medical device; treatment decisions must not rest on it alone."
)
#: the clinical numbers, as the HTML report lists them (each label goes through latin1() when drawn)
ROWS = CHART_ROWS
_QUALITY = {
    "ok": ("Quality: OK", (227, 244, 230)),
    "low_confidence": ("Quality: LOW CONFIDENCE - check before use", (255, 243, 205)),
    "rejected": ("Quality: REJECTED - no measurement", (248, 215, 218)),
}
_LATIN1 = {
    "—": "-",
    "–": "-",
    "→": "->",
    "≥": ">=",
    "≤": "<=",
    "σ": "SD",
    "…": "...",
    "’": "'",
    "‘": "'",
    "“": '"',
    "”": '"',
    "−": "-",
    "⚠": "!",
    "°": " deg",
    "×": "x",
}


def latin1(text: str) -> str:
    """``text`` in the built-in fonts' Latin-1 (a few symbols spelled out, anything else replaced by '?')."""
    for a, b in _LATIN1.items():
        text = text.replace(a, b)
    return text.encode("latin-1", "replace").decode("latin-1")


def _png(rgb: np.ndarray) -> io.BytesIO:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb, np.uint8)).save(buf, format="PNG")  # no metadata of the original
    buf.seek(0)
    return buf


def report_pdf(source: ExportSource, *, deidentify_: bool = False) -> bytes:
    """The report of the source's last record (a stored visit's current version) as PDF bytes, one A4 page."""
    try:
        from fpdf import FPDF
    except ImportError as exc:  # pragma: no cover - a dependency
        raise ExportError("the PDF report needs the fpdf2 package (pip install fpdf2)") from exc
    records = [deidentify(r) if deidentify_ else r for r in source.records]
    rec = records[-1]
    pdf = FPDF(orientation="P", unit="mm", format="A4")
    pdf.set_auto_page_break(False)
    pdf.set_margins(14, 12, 14)
    pdf.set_title("Wound measurement report")
    pdf.set_creator(f"woundview {__version__}")
    pdf.add_page()
    W = pdf.w - 28
    x0 = 14

    def text(
        s: str, size: float = 9, style: str = "", h: float = 4.6, w: float = 0, align: str = "L", ln: bool = True
    ) -> None:
        pdf.set_font("Helvetica", style, size)
        pdf.cell(w or W, h, latin1(s), align=align, new_x="LMARGIN" if ln else "RIGHT", new_y="NEXT" if ln else "TOP")

    text("Wound measurement report", 15, "B", 8)
    # who, which wound, when
    pat = rec.patient
    meta = [("Patient", pat.get("pseudonym") or "-")]
    if not deidentify_ and pat.get("name"):
        meta.append(("Name", pat["name"]))
    if not deidentify_ and pat.get("external_ref"):
        meta.append(("Record no.", pat["external_ref"]))
    meta += [("Wound", wound_text(rec)), ("Visit", _when(rec)), ("Measurement", version_text(rec))]
    if rec.device:
        meta.append(("Camera", camera_text(rec, deidentify_)))
    for i, (k, v) in enumerate(meta):
        pdf.set_font("Helvetica", "B", 9)
        pdf.cell(24, 4.6, latin1(k + ":"))
        pdf.set_font("Helvetica", "", 9)
        pdf.cell(
            W / 2 - 24 if i % 2 == 0 and len(str(v)) < 40 else W - 24,
            4.6,
            latin1(str(v))[:90],
            new_x="RIGHT" if (i % 2 == 0 and len(str(v)) < 40) else "LMARGIN",
            new_y="TOP" if (i % 2 == 0 and len(str(v)) < 40) else "NEXT",
        )
    if pdf.get_x() > x0 + 1:
        pdf.ln(4.6)
    # the verdict
    q = rec.quality_status
    title, fill = _QUALITY[q]
    pdf.ln(1.5)
    y = pdf.get_y()
    reasons = rec.quality_reasons[:4]
    box_h = 6.5 + 4.2 * len(reasons)
    pdf.set_fill_color(*fill)
    pdf.rect(x0, y, W, box_h, style="F")
    pdf.set_xy(x0 + 2, y + 1)
    text(title, 10, "B", 5, W - 4)
    for i, r in enumerate(reasons, 1):
        pdf.set_x(x0 + 4)
        r = r if len(r) <= 150 else r[:147] + "..."
        text(f"{i}. {r}", 7.5, "", 4.2, W - 6)
    if len(rec.quality_reasons) > 4:
        pdf.set_x(x0 + 4)
        text(f"(and {len(rec.quality_reasons) - 4} more in the HTML report)", 7.5, "I", 4.2, W - 6)
    pdf.set_y(y + box_h + 2)
    # the close-up with its outline, and the surface around the wound
    y = pdf.get_y()
    img_h = 62.0
    pics = []
    close = wound_closeup(rec)
    if close is not None:
        pics.append(close)
    surf = surface_closeup(rec, oblique=close is not None)
    if surf is not None:
        pics.append(surf)
    if not pics:
        text("No wound image stored.", 9, "I")
    else:
        col = (W - 4) / 2
        for i, (rgb, cap) in enumerate(pics[:2]):
            h_px, w_px = rgb.shape[:2]
            w_mm = min(col, img_h * w_px / h_px)
            h_mm = w_mm * h_px / w_px
            x = x0 + i * (col + 4) + (col - w_mm) / 2
            pdf.image(_png(rgb), x=x, y=y, w=w_mm, h=h_mm, alt_text=latin1(cap))
            pdf.set_xy(x0 + i * (col + 4), y + img_h + 0.5)
            text(cap, 7, "", 3.6, col, "C", ln=False)
        pdf.set_y(y + img_h + 5)
    # the clinical numbers
    quality = rec.quality
    text("Measurements", 11, "B", 6)
    pdf.set_draw_color(200, 200, 200)
    widths = (52, 58, W - 110)
    pdf.set_font("Helvetica", "B", 8.5)
    for w_, h_ in zip(widths, ("Measure", "Value +/- 1 SD", "Status")):
        pdf.cell(w_, 5, h_, border="B")
    pdf.ln(5)
    for name, key, f, unit in ROWS:
        pdf.set_font("Helvetica", "", 9)
        pdf.cell(widths[0], 5, latin1(name), border="B")
        pdf.cell(widths[1], 5, latin1(_fmt(rec.value(key), rec.sigma(key), f, unit)), border="B", align="R")
        st = quality.status_of(key)
        refs = [str(rec.quality_reasons.index(r) + 1) for r in quality.reasons_of(key) if r in rec.quality_reasons]
        pdf.set_font("Helvetica", "B" if st != "ok" else "", 9)
        pdf.set_text_color(*{"ok": (17, 102, 34), "low_confidence": (138, 90, 0), "rejected": (163, 0, 0)}[st])
        pdf.cell(
            widths[2],
            5,
            latin1("   " + STATUS_WORDS[st] + (f" ({', '.join(refs)})" if refs and st != "ok" else "")),
            border="B",
        )
        pdf.set_text_color(0, 0, 0)
        pdf.ln(5)
    sdc = rec.value("area_sdc_mm2")
    pdf.set_font("Helvetica", "", 8)
    pdf.cell(
        W,
        4.5,
        latin1(
            f"Smallest detectable area change: {_fmt(sdc, None, 0.01, 'cm²')}. "
            f"A change smaller than it is not called a change."
        ),
        new_x="LMARGIN",
        new_y="NEXT",
    )
    # the trend
    pdf.ln(1)
    text("Healing trend", 11, "B", 6)
    _trend(pdf, source.history, x0, pdf.get_y(), W, deidentify_)
    # the notice and the provenance, at the foot of the page
    prov = rec.provenance
    pdf.set_y(pdf.h - 12 - 16)
    pdf.set_draw_color(160, 160, 160)
    pdf.line(x0, pdf.get_y(), x0 + W, pdf.get_y())
    pdf.ln(1)
    pdf.set_font("Helvetica", "B", 8)
    pdf.multi_cell(W, 3.8, latin1(INTENDED_USE), new_x="LMARGIN", new_y="NEXT")
    pdf.set_font("Helvetica", "", 6.5)
    pdf.multi_cell(
        W,
        3.2,
        latin1(
            f"{version_text(rec)}; measurement {prov.get('measurement_id') or '-'}; woundview "
            f"{prov.get('algorithm_version') or '?'}, model {prov.get('model_version') or 'none'}; capture SHA-256 "
            f"{str(prov.get('capture_sha256') or '-')[:16]}...; report by woundview {__version__}. Uncertainties are "
            f"1 SD."
        ),
        new_x="LMARGIN",
        new_y="NEXT",
    )
    if pdf.pages_count != 1:  # pragma: no cover - the layout above is sized for one page
        raise ExportError(f"the PDF report took {pdf.pages_count} pages, not one")
    return bytes(pdf.output())


def _trend(pdf, history, x0: float, y0: float, W: float, deidentify_: bool) -> None:
    """A small area-over-days chart (left) and the visits with their reduction and the rules (right)."""
    pts = [] if history is None else [p for p in history.points if p.usable and p.days is not None]
    if not pts:
        pdf.set_font("Helvetica", "I", 8.5)
        pdf.cell(W, 5, "No usable measurements for a trend yet.", new_x="LMARGIN", new_y="NEXT")
        return
    cw, ch = 78.0, 44.0
    L, B = 12.0, 7.0
    xs = np.array([p.days for p in pts], float)
    ys = np.array([p.area_mm2 / 100 for p in pts], float)
    es = np.array([(p.area_sdc_mm2 or 0) / 100 for p in pts], float)
    x1 = max(63.0, float(xs.max()) * 1.08)
    y1 = float((ys + es).max()) * 1.15 or 1.0
    X = lambda d: x0 + L + (cw - L - 2) * d / x1  # noqa: E731
    Y = lambda a: y0 + ch - B - (ch - B - 2) * a / y1  # noqa: E731
    pdf.set_draw_color(130, 130, 130)
    pdf.line(X(0), Y(0), X(x1), Y(0))
    pdf.line(X(0), Y(0), X(0), Y(y1))
    pdf.set_font("Helvetica", "", 6.5)
    for wk in (4, 8):
        pdf.set_draw_color(215, 215, 215)
        pdf.line(X(7 * wk), Y(0), X(7 * wk), Y(y1))
        pdf.text(X(7 * wk) - 4, Y(0) + 3.5, f"week {wk}")
    pdf.set_draw_color(200, 140, 140)
    for frac, label in ((0.5, "-50 %"), (0.1, "-90 %")):
        pdf.set_dash_pattern(dash=1, gap=1)
        pdf.line(X(0), Y(ys[0] * frac), X(x1), Y(ys[0] * frac))
        pdf.set_dash_pattern()
        pdf.text(X(x1) - 8, Y(ys[0] * frac) - 0.7, label)
    pdf.text(x0, Y(y1 / 1.15) + 1, f"{y1 / 1.15:.2f}")
    pdf.text(x0 + 6, Y(0) + 1, "0")
    pdf.text(x0, y0 + 2, "cm²")
    pdf.text(X(0), y0 + ch, "days since the first visit")
    pdf.set_draw_color(31, 95, 168)
    pdf.set_line_width(0.5)
    for i in range(1, len(pts)):
        pdf.line(X(xs[i - 1]), Y(ys[i - 1]), X(xs[i]), Y(ys[i]))
    pdf.set_line_width(0.25)
    for x, y, e, p in zip(xs, ys, es, pts):
        if e > 0:
            pdf.line(X(x), Y(y - e), X(x), Y(y + e))
        pdf.set_fill_color(*((255, 255, 255) if p.area_quality == "low_confidence" else (31, 95, 168)))
        pdf.ellipse(X(x) - 0.9, Y(y) - 0.9, 1.8, 1.8, style="FD")
    pdf.set_draw_color(0, 0, 0)
    # the visits (the latest that fit) and the rules
    tx, tw = x0 + cw + 4, W - cw - 4
    pdf.set_xy(tx, y0)
    widths = (22, 11, 16, 17, tw - 66)
    pdf.set_font("Helvetica", "B", 7.5)
    for w_, h_ in zip(widths, ("Visit", "Day", "Area cm²", "Reduction", "Change")):
        pdf.cell(w_, 4, latin1(h_), border="B")
    pdf.ln(4)
    shown = history.points[-6:]
    for p in shown:
        pdf.set_x(tx)
        when = (str(p.visited_at.year) if deidentify_ else p.visited_at.strftime("%Y-%m-%d")) if p.visited_at else "-"
        cells = (
            when,
            "" if p.days is None else f"{p.days:.0f}",
            "-" if p.area_mm2 is None else f"{p.area_mm2 / 100:.2f}",
            "-" if p.par_pct is None else f"{p.par_pct:.0f} %",
            p.change or ("baseline" if p.visit_id == history.baseline_visit_id else p.area_quality),
        )
        pdf.set_font("Helvetica", "", 7.5)
        for w_, c in zip(widths, cells):
            pdf.cell(w_, 4, latin1(str(c))[:28])
        pdf.ln(4)
    if len(history.points) > len(shown):
        pdf.set_x(tx)
        pdf.set_font("Helvetica", "I", 7)
        pdf.cell(tw, 3.6, f"(the last {len(shown)} of {len(history.points)} visits)", new_x="LMARGIN", new_y="NEXT")
    pdf.ln(1)
    for r in history.rules:
        pdf.set_x(tx)
        pdf.set_font("Helvetica", "B" if r.status == "not_met" else "", 7)
        pdf.set_text_color(
            *((163, 0, 0) if r.status == "not_met" else (17, 102, 34) if r.status == "met" else (60, 60, 60))
        )
        pdf.multi_cell(
            tw, 3.4, latin1(("! " if r.status == "not_met" else "") + r.message), new_x="LMARGIN", new_y="NEXT"
        )
    pdf.set_text_color(0, 0, 0)
    pdf.set_y(max(pdf.get_y(), y0 + ch + 1))


def write_pdf(source: ExportSource, out: Path, *, deidentify_: bool = False) -> None:
    atomic_write_bytes(Path(out), report_pdf(source, deidentify_=deidentify_))


__all__ = ["report_pdf", "write_pdf", "INTENDED_USE", "latin1"]
