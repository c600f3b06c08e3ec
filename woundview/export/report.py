"""A one-page, print-ready HTML report: wound image, a 3D view, the measurements with quality and
uncertainty, the observations and the healing trend.  Self-contained (images inline), A4 when printed.

Images are decoded and re-encoded as PNG before they are embedded, so no
metadata of the original file (EXIF, PNG text chunks) reaches the report.
"""

from __future__ import annotations

import base64
import html
import math
from datetime import datetime
from pathlib import Path

import numpy as np

from .. import __version__
from ..io import atomic_write_bytes, encode_color
from ..types import QUALITY_STATUSES, STATUS_WORDS
from .closeup import surface_closeup, wound_closeup
from .source import ExportRecord, ExportSource, deidentify

#: the clinical numbers in the order a chart lists them (label, key, factor to the unit, unit): both reports
CHART_ROWS = (
    ("Length (head–toe)", "length_mm", 0.1, "cm"),
    ("Width", "width_mm", 0.1, "cm"),
    ("Depth (deepest)", "max_depth_mm", 0.1, "cm"),
    ("Area (3D surface)", "area_mm2", 0.01, "cm²"),
    ("Perimeter", "perimeter_mm", 0.1, "cm"),
    ("Volume", "volume_mm3", 0.001, "cm³"),
)

_CSS = """
@page { size: A4; margin: 12mm; }
body { font: 10pt/1.35 -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif; color: #222; margin: 0; }
.page { max-width: 186mm; margin: 0 auto; }
h1 { font-size: 15pt; margin: 0 0 2mm; } h2 { font-size: 11pt; margin: 4mm 0 1.5mm; border-bottom: 1px solid #ccc; }
.meta { display: grid; grid-template-columns: repeat(3, 1fr); gap: 1mm 6mm; font-size: 9pt; }
.meta b { color: #555; font-weight: 600; }
.q { padding: 2mm 3mm; border-radius: 2mm; margin: 3mm 0; font-weight: 600; }
.q.ok { background: #e3f4e6; } .q.low_confidence { background: #fff3cd; } .q.rejected { background: #f8d7da; }
.q ul { margin: 1mm 0 0; font-weight: normal; }
.imgs { display: flex; gap: 4mm; } .imgs figure { margin: 0; flex: 1; text-align: center; }
.imgs img { width: 100%; max-height: 62mm; object-fit: contain; border: 1px solid #ddd; }
figcaption { font-size: 8pt; color: #555; }
table { border-collapse: collapse; width: 100%; font-size: 9pt; }
td, th { border-bottom: 1px solid #e3e3e3; padding: 0.8mm 1.5mm; text-align: left; }
td.n { text-align: right; font-variant-numeric: tabular-nums; }
.flag { color: #a30000; font-weight: 600; } .met { color: #116622; }
td.st { white-space: nowrap; } td.st.low_confidence { color: #8a5a00; font-weight: 600; }
td.st.rejected { color: #a30000; font-weight: 600; }
.foot { font-size: 7.5pt; color: #666; margin-top: 3mm; }
.cols { display: flex; gap: 5mm; } .cols > div { flex: 1; }
@media print { .page { max-width: none; } }
"""


def camera_text(rec, deidentify_: bool) -> str:
    """The camera a record was taken with: its name or model, and its serial number unless de-identified."""
    dev = rec.device.get("name") or rec.device.get("model") or ""
    if not deidentify_ and rec.device.get("serial"):
        dev += f" (s/n {rec.device['serial']})"
    return dev


def _png_data_uri(rgb: np.ndarray) -> str:

    data = encode_color(rgb, ".png")
    if data is None:
        raise ValueError("could not encode the report image")
    return "data:image/png;base64," + base64.b64encode(data).decode()


def _fmt(v: float | None, s: float | None, factor: float, unit: str) -> str:
    """Value ± 1σ with as many decimals as the uncertainty's first significant digit (2 without one)."""
    if v is None:
        return "—"
    digits = 2
    if s is not None and s * factor > 0:
        digits = int(min(4, max(0, -math.floor(math.log10(s * factor)))))
        digits = max(digits, 2)
    t = f"{v * factor:.{digits}f}"
    if s is not None:
        t += f" ± {s * factor:.{digits}f}"
    return f"{t} {unit}"


_BOX_NAMES = {"box_length_mm": "L", "box_width_mm": "W", "box_depth_mm": "D"}


def _status_cell(quality, keys: tuple[str, ...], overall_reasons: list[str]) -> str:
    """A table cell with the status of the numbers ``keys`` and the numbers of its reasons in the list
    above the table (the overall reasons, numbered); for several numbers with different statuses each
    is named (the box: "L, W: OK; D: Low confidence (1)")."""

    def one(k: str) -> str:
        refs = [str(overall_reasons.index(r) + 1) if r in overall_reasons else r for r in quality.reasons_of(k)]
        status = quality.status_of(k)
        return STATUS_WORDS[status] + (f" ({', '.join(refs)})" if refs and status != "ok" else "")

    texts = [one(k) for k in keys]
    worst = max((quality.status_of(k) for k in keys), key=QUALITY_STATUSES.index)
    if len(set(texts)) == 1:
        text = texts[0]
    else:
        groups: dict[str, list[str]] = {}
        for k, t in zip(keys, texts):
            groups.setdefault(t, []).append(_BOX_NAMES.get(k, k))
        text = "; ".join(f"{', '.join(names)}: {t}" for t, names in groups.items())
    return f"<td class='st {worst}' data-status='{worst}'>{html.escape(text)}</td>"


def _when(rec: ExportRecord) -> str:
    if rec.deidentified:
        return str(rec.visit.get("year") or "—")
    t = rec.visit.get("visited_at")
    return t.strftime("%Y-%m-%d %H:%M UTC") if isinstance(t, datetime) else "—"


def trend_svg(history, *, width: int = 330, height: int = 150) -> str:
    pts = [p for p in history.points if p.usable and p.days is not None]
    if len(pts) < 1:
        return "<p>No usable measurements for a trend.</p>"
    xs = np.array([p.days for p in pts])
    ys = np.array([p.area_mm2 / 100 for p in pts])
    es = np.array([(p.area_sdc_mm2 or 0) / 100 for p in pts])
    x1 = max(63.0, float(xs.max()) * 1.08)  # room for the week-8 label
    y1 = float((ys + es).max()) * 1.15 or 1.0
    L, R, T, B = 38, 8, 8, 26
    X = lambda x: L + (width - L - R) * x / x1  # noqa: E731
    Y = lambda y: T + (height - T - B) * (1 - y / y1)  # noqa: E731
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}" font-size="8">'
    ]
    parts.append(f'<line x1="{L}" y1="{Y(0)}" x2="{width - R}" y2="{Y(0)}" stroke="#888"/>')
    parts.append(f'<line x1="{L}" y1="{T}" x2="{L}" y2="{Y(0)}" stroke="#888"/>')
    a0 = ys[0]
    for frac, label in ((0.5, "−50 %"), (0.1, "−90 %")):
        parts.append(
            f'<line x1="{L}" y1="{Y(a0 * frac):.1f}" x2="{width - R}" y2="{Y(a0 * frac):.1f}" '
            f'stroke="#c99" stroke-dasharray="3,3"/><text x="{width - R - 2}" y="{Y(a0 * frac) - 2:.1f}" '
            f'text-anchor="end" fill="#a66">{label}</text>'
        )
    for wk in (4, 8):
        parts.append(
            f'<line x1="{X(7 * wk):.1f}" y1="{T}" x2="{X(7 * wk):.1f}" y2="{Y(0)}" stroke="#ddd"/>'
            f'<text x="{X(7 * wk):.1f}" y="{height - 14}" text-anchor="middle">week {wk}</text>'
        )
    parts.append(f'<text x="{L}" y="{height - 3}">days since first visit</text>')
    parts.append(
        f'<text x="3" y="{T + 6}">cm²</text><text x="{L - 3}" y="{Y(y1 / 1.15):.1f}" '
        f'text-anchor="end">{y1 / 1.15:.2f}</text><text x="{L - 3}" y="{Y(0):.1f}" text-anchor="end">0</text>'
    )
    path = " ".join(f"{'M' if i == 0 else 'L'}{X(x):.1f},{Y(y):.1f}" for i, (x, y) in enumerate(zip(xs, ys)))
    parts.append(f'<path d="{path}" fill="none" stroke="#1f5fa8" stroke-width="1.5"/>')
    for x, y, e, p in zip(xs, ys, es, pts):
        if e > 0:
            parts.append(
                f'<line x1="{X(x):.1f}" y1="{Y(y - e):.1f}" x2="{X(x):.1f}" y2="{Y(y + e):.1f}" stroke="#1f5fa8"/>'
            )
        fill = "#fff" if p.area_quality == "low_confidence" else "#1f5fa8"  # the area's own status
        parts.append(f'<circle cx="{X(x):.1f}" cy="{Y(y):.1f}" r="2.5" fill="{fill}" stroke="#1f5fa8"/>')
    parts.append("</svg>")
    return "".join(parts)


def wound_text(rec: ExportRecord) -> str:
    """The wound's label and body site ("left-heel, left heel"); a site not recorded is not printed."""
    from ..records.importer import UNKNOWN_SITE

    label, site = rec.wound.get("label"), rec.wound.get("body_site")
    parts = [x for x in (label, site if site and site != UNKNOWN_SITE and site != label else None) if x]
    return ", ".join(parts) or "—"


def version_text(rec: ExportRecord) -> str:
    """Which version the numbers are, as the app and the store number and label it:
    "Version 2 of 3 (current): removed a region on image 1"."""
    prov = rec.provenance
    n, of, label = prov.get("version") or 1, prov.get("versions"), prov.get("label")
    text = f"Version {n}" + (f" of {of}" if of else "") + (" (current)" if prov.get("current") else "")
    return text + (f": {label}" if label and not rec.deidentified else "")


def report_html(source: ExportSource, *, deidentify_: bool = False) -> str:
    records = [deidentify(r) if deidentify_ else r for r in source.records]
    rec = records[-1]
    e = html.escape
    images = []
    try:
        close = wound_closeup(rec)
    except Exception:
        close = ("", "Wound image unreadable")
    if close is not None:
        images.append((_png_data_uri(close[0]) if len(close[0]) else "", close[1]))
    if not images:
        flat = surface_closeup(rec, oblique=False)
        if flat is not None:
            images.append((_png_data_uri(flat[0]), flat[1]))
    oblique = surface_closeup(rec)
    if oblique is not None:
        images.append((_png_data_uri(oblique[0]), oblique[1]))
    q = rec.quality_status
    qtext = {
        "ok": "Quality: OK",
        "low_confidence": "Quality: LOW CONFIDENCE — check before use",
        "rejected": "Quality: REJECTED — no measurement",
    }[q]
    reasons = "".join(f"<li>{e(r)}</li>" for r in rec.quality_reasons)
    quality = rec.quality
    rows = [*CHART_ROWS, ("Mean depth", "mean_depth_mm", 0.1, "cm")]
    table = "".join(
        f"<tr><td>{e(n)}</td><td class='n'>{e(_fmt(rec.value(k), rec.sigma(k), f, u))}</td>"
        f"{_status_cell(quality, (k,), rec.quality_reasons)}</tr>"
        for n, k, f, u in rows
    )
    box_keys = ("box_length_mm", "box_width_mm", "box_depth_mm")
    box = [rec.value(k) for k in box_keys]
    table += (
        "<tr><td>Box extents (reference method)</td><td class='n'>"
        + (" × ".join(f"{b / 10:.2f}" for b in box) + " cm" if all(b is not None for b in box) else "—")
        + f"</td>{_status_cell(quality, box_keys, rec.quality_reasons)}</tr>"
    )
    sdc = rec.value("area_sdc_mm2")
    table += (
        f"<tr><td>Smallest detectable area change</td><td class='n'>{_fmt(sdc, None, 0.01, 'cm²')}</td>"
        f"{_status_cell(quality, ('area_mm2',), rec.quality_reasons)}</tr>"
    )
    obs_html = ""
    for o in rec.observations:
        items = []
        for u in o.get("undermining") or []:
            items.append(f"undermining {u['depth_mm'] / 10:.1f} cm from {u['from_clock']} to {u['to_clock']} o'clock")
        for t in o.get("tunnelling") or []:
            items.append(f"tunnelling {t['depth_mm'] / 10:.1f} cm at {t['clock']} o'clock")
        if o.get("tissue"):
            items.append("tissue " + ", ".join(f"{k} {v:.0f} %" for k, v in o["tissue"].items()))
        if o.get("exudate_amount"):
            items.append(
                f"exudate {o['exudate_amount']}" + (f" ({o['exudate_type']})" if o.get("exudate_type") else "")
            )
        if o.get("note"):
            items.append(o["note"])
        obs_html += "<li>" + e("; ".join(items)) + "</li>"
    trend = ""
    if source.history is not None and source.history.points:
        h = source.history
        trows = ""
        for p in h.points:
            when = (
                (str(p.visited_at.year) if deidentify_ else p.visited_at.strftime("%Y-%m-%d")) if p.visited_at else "—"
            )
            area = f"{p.area_mm2 / 100:.2f}" if p.area_mm2 is not None else "—"
            par = f"{p.par_pct:.0f} %" if p.par_pct is not None else "—"
            trows += (
                f"<tr><td>{e(when)}</td><td class='n'>{'' if p.days is None else f'{p.days:.0f}'}</td>"
                f"<td class='n'>{area}</td><td class='n'>{par}</td><td>{e(p.change or ('baseline' if p.visit_id == h.baseline_visit_id else p.area_quality))}</td></tr>"
            )
        rules = "".join(
            f"<li class='{'flag' if r.status == 'not_met' else 'met' if r.status == 'met' else ''}'>"
            f"{'⚠ ' if r.status == 'not_met' else ''}{e(r.message)}</li>"
            for r in h.rules
        )
        trend = (
            f"<h2>Healing trend</h2><div class='cols'><div>{trend_svg(h)}</div><div><table><tr><th>Visit</th>"
            f"<th>Day</th><th>Area cm²</th><th>Reduction</th><th>Change</th></tr>{trows}</table></div></div>"
            f"<ul>{rules}</ul>"
        )
    pat = rec.patient
    meta = [("Patient", pat.get("pseudonym") or "—")]
    if not deidentify_ and pat.get("name"):
        meta.append(("Name", pat["name"]))
    if not deidentify_ and pat.get("external_ref"):
        meta.append(("Record no.", pat["external_ref"]))
    meta += [
        ("Wound", wound_text(rec)),
        ("Visit", _when(rec)),
        (
            "Clock convention",
            {"heel": "heel at 12, toes at 6", "head": "head at 12, feet at 6"}.get(
                rec.wound.get("clock_reference") or "head"
            ),
        ),
    ]
    if rec.device:
        meta.append(("Camera", camera_text(rec, deidentify_)))
    meta_html = "".join(f"<div><b>{e(k)}:</b> {e(str(v))}</div>" for k, v in meta)
    imgs = "".join(
        f"<figure>{f'<img src={chr(34)}{u}{chr(34)} alt={chr(34)}{e(c)}{chr(34)}>' if u else ''}"
        f"<figcaption>{e(c)}</figcaption></figure>"
        for u, c in images
    )
    prov = rec.provenance
    foot = (
        f"{e(version_text(rec))}. Measurement {e(str(prov.get('measurement_id') or '—'))}; "
        f"woundview {e(str(prov.get('algorithm_version') or '?'))}, model {e(str(prov.get('model_version') or 'none'))}; "
        f"capture SHA-256 {e(str(prov.get('capture_sha256') or '—')[:16])}…; report by woundview {__version__}. "
        f"Uncertainties are 1σ. A change smaller than the smallest detectable change is not called a change."
    )
    return (
        f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>Wound report</title>"
        f"<style>{_CSS}</style></head><body><div class='page'><h1>Wound measurement report</h1>"
        f"<div class='meta'>{meta_html}</div><div class='q {q}'>{qtext}"
        f"{f'<ol>{reasons}</ol>' if reasons else ''}</div><div class='imgs'>{imgs}</div>"
        f"<h2>Measurements</h2><table><tr><th>Measure</th><th>Value ± 1σ</th><th>Quality</th></tr>{table}</table>"
        f"{f'<h2>Clinician observations</h2><ul>{obs_html}</ul>' if obs_html else ''}{trend}"
        f"<div class='foot'>{foot}</div></div></body></html>"
    )


def write_report(source: ExportSource, out: Path, *, deidentify_: bool = False) -> None:
    atomic_write_bytes(Path(out), report_html(source, deidentify_=deidentify_).encode("utf-8"))
