"""Verdicts over the phantom family: is every number that says ``ok`` within its tolerance?

For each member (a seed of :mod:`woundview.phantom.family`, rendered once into a cache folder) the
``measure`` command runs in a fresh process (ground-truth masks, or the shipped model's with
``masks="model"``), and every number is scored against ``gt/measurements.json``:

* its error and whether it lies within the issue's tolerance (:func:`tolerance`);
* its own verdict (``quality.by_measure[key].status``) — ``ok`` or not;
* whether the reported 1σ covers the error at 2σ.

Depth and volume are judged only where the true max depth is above the capture's detection limit
(``depth_detection.limit_mm`` of the measurement; 1 mm when it has none).  A rejected member counts
as "not ok" and "not within" for every number.  Kept keyframes are scored too: the wound bed's
mean displacement under each kept keyframe's pose against the ground truth's.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..progress import ProgressFn

log = logging.getLogger(__name__)

__all__ = ["KEYS", "tolerance", "score_member", "summarise", "format_table", "run_family_bench", "MemberScore"]

#: the numbers judged, in table order
KEYS = (
    "area_mm2",
    "perimeter_mm",
    "length_mm",
    "width_mm",
    "max_depth_mm",
    "volume_mm3",
    "box_length_mm",
    "box_width_mm",
    "box_depth_mm",
)
RELATIVE = ("area_mm2", "perimeter_mm", "volume_mm3")
DEPTH_JUDGED = ("max_depth_mm", "volume_mm3")
#: the numbers that must never be ok but outside tolerance
STRICT = ("area_mm2", "length_mm", "width_mm", "max_depth_mm")


def tolerance(key: str, gt: dict) -> float | None:
    """The issue's tolerance of ``key`` in its own unit (mm, mm², mm³), from the ground truth."""
    from ..measure import number_tolerance  # the same rule the verdicts hold a number to

    return number_tolerance(key, gt)


@dataclass
class MemberScore:
    member: str
    status: str
    numbers: dict[str, dict] = field(default_factory=dict)  # key -> {error, rel_error, tol, within, ok, sigma, covered}
    keyframes: dict = field(default_factory=dict)
    note: str = ""
    cpu_s: float = float("nan")
    params: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "member": self.member,
            "status": self.status,
            "numbers": self.numbers,
            "keyframes": self.keyframes,
            "note": self.note,
            "cpu_s": self.cpu_s,
            "params": self.params,
        }


def _read_poses_kf(path: Path) -> dict[int, np.ndarray]:
    out = {}
    if not path.is_file():
        return out
    for line in path.read_text().splitlines():
        v = line.split()
        if len(v) == 17:
            out[int(v[0])] = np.array([float(x) for x in v[1:]]).reshape(4, 4)
    return out


def keyframe_displacements(member_dir: Path, out_dir: Path, reference: int | None) -> dict:
    """Mean wound-bed displacement (mm) under each kept keyframe's pose, against the ground truth's."""
    from ..phantom.output import read_gt_poses
    from ..types import Mesh, invert_rigid

    est = _read_poses_kf(out_dir / "poses.txt")
    if not est or reference is None:
        return {}
    gt_poses = read_gt_poses(member_dir / "gt" / "poses.txt")
    bed = Mesh.load_ply(member_dir / "gt" / "wound_bed.ply", frame="world").vertices_m
    bed = bed[:: max(1, len(bed) // 4000)]
    T_ref_w = invert_rigid(gt_poses[reference])
    disp = {}
    for idx, T in est.items():
        if idx == reference or idx >= len(gt_poses):
            continue
        p_k = (bed - gt_poses[idx][:3, 3]) @ gt_poses[idx][:3, :3]  # world → keyframe camera
        true = bed @ T_ref_w[:3, :3].T + T_ref_w[:3, 3]
        got = p_k @ T[:3, :3].T + T[:3, 3]
        disp[str(idx)] = float(np.linalg.norm(got - true, axis=1).mean() * 1e3)
    return {"kept": len(est), "displacement_mm": disp, "worst_mm": max(disp.values()) if disp else 0.0}


def score_member(member: str, gt: dict, m: dict | None, *, note: str = "") -> MemberScore:
    """Score one measurements.json (None: the command failed) against its ground truth."""
    if m is None:
        s = MemberScore(member, "failed", note=note)
        for k in KEYS:
            s.numbers[k] = {
                "error": None,
                "tol": tolerance(k, gt),
                "within": False,
                "ok": False,
                "covered": False,
                "judged": True,
            }
        return s
    q = m.get("quality") or {}
    status = q.get("status", "?")
    by = q.get("by_measure") or {}
    limit = ((m.get("depth_detection") or {}).get("limit_mm")) or 1.0
    s = MemberScore(member, status, note=note or "; ".join(q.get("reasons", []))[:300])
    for k in KEYS:
        tol = tolerance(k, gt)
        judged = not (k in DEPTH_JUDGED and gt["max_depth_mm"] <= limit)
        v, g = m.get(k), gt.get(k)
        sig = (m.get("uncertainty") or {}).get(k)
        ok = status != "rejected" and (by.get(k, {}).get("status", status) == "ok")
        if v is None:
            s.numbers[k] = {
                "error": None,
                "tol": tol,
                "within": False,
                "ok": False,
                "covered": False,
                "judged": judged,
                "sigma": sig,
            }
            continue
        err = float(v) - float(g)
        s.numbers[k] = {
            "error": err,
            "rel_error": None if not g else 100.0 * err / g,
            "tol": tol,
            "within": bool(abs(err) <= tol),
            "ok": bool(ok),
            "sigma": sig,
            "covered": bool(sig is not None and abs(err) <= 2.0 * float(sig)),
            "judged": judged,
        }
    return s


def summarise(scores: Sequence[MemberScore]) -> dict:
    """Per number: median / 95th-percentile |error|, shares ok, ok-but-outside, within-but-not-ok, 2σ coverage."""
    rows = {}
    tot = {"numbers": 0, "ok_outside": 0, "within": 0, "within_ok": 0, "covered": 0, "measured": 0}
    for k in KEYS:
        cells = [s.numbers[k] for s in scores if s.numbers[k].get("judged", True)]
        n = len(cells)
        errs = [
            abs(c["rel_error"] if k in RELATIVE and c.get("rel_error") is not None else c["error"])
            for c in cells
            if c.get("error") is not None
        ]
        ok = sum(c["ok"] for c in cells)
        ok_out = sum(c["ok"] and not c["within"] for c in cells)
        within = sum(c["within"] for c in cells)
        within_not_ok = sum(c["within"] and not c["ok"] for c in cells)
        measured = [c for c in cells if c.get("error") is not None]
        covered = sum(c["covered"] for c in measured)
        rows[k] = {
            "n": n,
            "unit": "%" if k in RELATIVE else "mm",
            "median_abs_error": float(np.median(errs)) if errs else None,
            "p95_abs_error": float(np.percentile(errs, 95)) if errs else None,
            "within": within / n if n else None,
            "ok": ok / n if n else None,
            "ok_outside": ok_out / n if n else None,
            "ok_outside_count": ok_out,
            "within_not_ok": within_not_ok / n if n else None,
            "ok_of_within": (within - within_not_ok) / within if within else None,
            "coverage_2sigma": covered / len(measured) if measured else None,
        }
        tot["numbers"] += n
        tot["ok_outside"] += ok_out
        tot["within"] += within
        tot["within_ok"] += within - within_not_ok
        tot["covered"] += covered
        tot["measured"] += len(measured)
    kf = [s.keyframes for s in scores if s.keyframes]
    worst = [k["worst_mm"] for k in kf]
    overall = {
        "members": len(scores),
        "numbers": tot["numbers"],
        "ok_outside": tot["ok_outside"] / tot["numbers"] if tot["numbers"] else None,
        "ok_outside_count": tot["ok_outside"],
        "ok_of_within": tot["within_ok"] / tot["within"] if tot["within"] else None,
        "coverage_2sigma": tot["covered"] / tot["measured"] if tot["measured"] else None,
        "status": {st: sum(1 for s in scores if s.status == st) for st in sorted({s.status for s in scores})},
        "keyframes": None
        if not kf
        else {
            "members": len(kf),
            "worst_median_mm": float(np.median(worst)),
            "worst_p95_mm": float(np.percentile(worst, 95)),
            "worst_max_mm": float(np.max(worst)),
            "share_worst_le_0.3mm": float(np.mean(np.array(worst) <= 0.3)),
            "kept_ge_3": float(np.mean([k["kept"] >= 3 for k in kf])),
        },
    }
    return {"keys": rows, "overall": overall}


def _pct(x) -> str:
    return "—" if x is None else f"{100 * x:.0f} %"


def _num(x, unit) -> str:
    return "—" if x is None else (f"{x:.1f} %" if unit == "%" else f"{x:.2f} mm")


def format_table(summary: dict, *, title: str = "") -> str:
    lines = [title] if title else []
    lines += [
        "| number | n | median \\|err\\| | p95 \\|err\\| | within tol | ok | ok but outside | within but not ok "
        "| ok of within | 2σ coverage |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for k, r in summary["keys"].items():
        lines.append(
            f"| {k} | {r['n']} | {_num(r['median_abs_error'], r['unit'])} | "
            f"{_num(r['p95_abs_error'], r['unit'])} | {_pct(r['within'])} | {_pct(r['ok'])} | "
            f"{_pct(r['ok_outside'])} ({r['ok_outside_count']}) | {_pct(r['within_not_ok'])} | "
            f"{_pct(r['ok_of_within'])} | {_pct(r['coverage_2sigma'])} |"
        )
    o = summary["overall"]
    lines.append("")
    lines.append(
        f"overall: {o['members']} members, {o['numbers']} numbers judged; ok but outside tolerance "
        f"{o['ok_outside_count']} ({_pct(o['ok_outside'])}); ok of the numbers within tolerance "
        f"{_pct(o['ok_of_within'])}; 2σ coverage {_pct(o['coverage_2sigma'])}; status "
        + ", ".join(f"{k} {v}" for k, v in o["status"].items())
    )
    kf = o.get("keyframes")
    if kf:
        lines.append(
            f"kept keyframes: worst per member median {kf['worst_median_mm']:.2f} mm, p95 "
            f"{kf['worst_p95_mm']:.2f} mm, max {kf['worst_max_mm']:.2f} mm; worst ≤ 0.3 mm on "
            f"{_pct(kf['share_worst_le_0.3mm'])}; ≥ 3 keyframes kept on {_pct(kf['kept_ge_3'])}"
        )
    return "\n".join(lines)


def ensure_member(cache: Path, seed: int, frames: int, markers: bool = True) -> Path:
    """The member's phantom folder in ``cache`` (rendered on first use)."""
    from ..phantom.output import write_member

    d = Path(cache) / f"family-{int(seed)}-f{int(frames)}"
    if (d / "gt" / "family.json").is_file():
        return d
    tmp = d.with_name(d.name + ".tmp")
    write_member(tmp, int(seed), frames=frames, markers=markers)
    tmp.rename(d)
    return d


def _measure(
    member_dir: Path, out: Path, masks: str, timeout_s: float, model: str | None = None
) -> tuple[dict | None, float, str]:
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    args = [sys.executable, "-m", "woundview", "measure", str(member_dir), "--out", str(out)]
    if masks == "gt":
        args += ["--masks", str(member_dir / "gt" / "masks")]
    elif model is not None:
        args += ["--model", str(model)]
    try:
        r = subprocess.run(args, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return None, float("nan"), f"timed out after {timeout_s:.0f} s"
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    f = out / "measurements.json"
    if not f.is_file():
        errs = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
        return None, cpu, errs[-1] if errs else (r.stderr.strip().splitlines() or ["failed"])[-1]
    return json.loads(f.read_text()), cpu, ""


def remeasure_stored(member_dir: Path, stored: Path, out: Path, masks: str = "gt") -> tuple[dict | None, float, str]:
    """Transfer and measure again, with this code, the surface a past ``measure`` wrote to ``stored``.

    The reconstruction (``mesh.ply``, the keyframes and their poses in ``reconstruction.json``) is read back,
    not recomputed, so only the measurement stage's code differs from the run that wrote it: the way to
    tune the 1σ and the rules on many members in seconds each.  The mesh comes back as stored (float32
    vertices, ≈ 30 nm at 45 cm), so the numbers can differ from a fresh ``measure`` in the last digits.
    Ground-truth masks only (a model's masks are not stored for every keyframe's probabilities).
    """
    import resource

    from ..io import write_json
    from ..pipeline.measure import MeasureConfig, MeasureResult, _finish, _measure_into, _views
    from ..pipeline.reconstruct import Reconstruction
    from ..registration import KeyframeResult
    from ..sources import read_capture
    from ..sources.folder import load_masks_dir
    from ..types import Measurements, Mesh

    if masks != "gt":
        return None, float("nan"), "remeasure: ground-truth masks only"
    rj = stored / "reconstruction.json"
    if not rj.is_file() or not (stored / "mesh.ply").is_file():
        old = stored / "measurements.json"  # a rejected run stores no surface: its verdict stands
        if old.is_file():
            return json.loads(old.read_text()), float("nan"), "not remeasured (no stored surface)"
        return None, float("nan"), f"{stored}: no stored reconstruction"
    before = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.perf_counter()
    r = json.loads(rj.read_text())
    cap = read_capture(member_dir)
    given = load_masks_dir(member_dir / "gt" / "masks", cap.frames)
    kfs = [
        KeyframeResult(
            int(k["index"]),
            np.asarray(k["T_reference_keyframe"], float),
            kept=bool(k["kept"]),
            reason=k.get("reason"),
            fitness=k.get("fitness"),
            rmse_m=k.get("rmse_m"),
            method=k.get("method", ""),
        )
        for k in r["keyframes"]
    ]
    mesh = Mesh.load_ply(stored / "mesh.ply")
    from types import SimpleNamespace

    recon = Reconstruction(
        mesh,
        int(r["reference_frame"]),
        kfs,
        dict(r.get("timings_s") or {}),
        r.get("fit_residual_m"),
        cloud=SimpleNamespace(rim_steepness=r.get("rim_steepness")),
        config=SimpleNamespace(mesher=r.get("mesher"), registration=r.get("registration")),
    )
    cfg = MeasureConfig()
    used = {k.index: np.asarray(given[k.index], bool) for k in recon.kept if k.index in given}
    names = {f.index: f.name for f in cap.frames}
    result = MeasureResult(Measurements(), cfg, recon, used, names, "given", _views(cap, recon, used), cap.intrinsics)
    result = _finish(_measure_into(result), t0)
    m = result.to_json()
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "measurements.json", m)
    if result.outcome is not None:
        write_json(out / "boundary.json", result.outcome.boundary_json())
    (out / "poses.txt").write_text((stored / "poses.txt").read_text() if (stored / "poses.txt").is_file() else "")
    after = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return json.loads((out / "measurements.json").read_text()), cpu, ""


def run_family_bench(
    seeds: Sequence[int],
    *,
    frames: int = 40,
    masks: str = "gt",
    cache: str | Path,
    workdir: str | Path,
    reuse: bool = False,
    named: Sequence[str] = (),
    timeout_s: float = 900,
    progress: ProgressFn | None = None,
    remeasure_from: str | Path | None = None,
    model: str | Path | None = None,
) -> tuple[list[MemberScore], dict[str, MemberScore]]:
    """Measure and score each seed (and each named preset, reported apart) → (scores, named scores).

    ``remeasure_from``: a past run's workdir; each member's stored surface there is transferred and
    measured again with this code (:func:`remeasure_stored`) instead of a fresh ``measure``.
    """
    from ..phantom.output import write_phantom

    cache, workdir = Path(cache), Path(workdir)
    cache.mkdir(parents=True, exist_ok=True)
    workdir.mkdir(parents=True, exist_ok=True)
    scores: list[MemberScore] = []
    jobs = [("seed", s) for s in seeds] + [("named", n) for n in named]
    named_scores: dict[str, MemberScore] = {}
    for i, (kind, x) in enumerate(jobs):
        if kind == "seed":
            name = f"family-{int(x)}"
            if progress:
                progress(f"{name}: rendering", i / len(jobs))
            d = ensure_member(cache, int(x), frames)
        else:
            name = str(x)
            d = cache / f"{name}-f{frames}"
            if not (d / "gt" / "measurements.json").is_file():
                write_phantom(d, preset=name, frames=frames)
        gt = json.loads((d / "gt" / "measurements.json").read_text())
        out = workdir / f"{name}-f{frames}-{masks}"
        if progress:
            progress(f"{name}: measuring", (i + 0.5) / len(jobs))
        if reuse and (out / "measurements.json").is_file():
            m, cpu, note = json.loads((out / "measurements.json").read_text()), float("nan"), ""
        elif remeasure_from is not None:
            m, cpu, note = remeasure_stored(d, Path(remeasure_from) / out.name, out, masks)
        else:
            m, cpu, note = _measure(d, out, masks, timeout_s, None if model is None else str(Path(model).resolve()))
        s = score_member(name, gt, m, note=note)
        s.cpu_s = cpu
        fam = d / "gt" / "family.json"
        if fam.is_file():
            p = json.loads(fam.read_text())
            s.params = {
                k: p.get(k)
                for k in (
                    "wall",
                    "long_axis_mm",
                    "aspect",
                    "depth_mm",
                    "skin",
                    "limb_radius_mm",
                    "sweep",
                    "jitter",
                    "skin_tone",
                )
            }
            s.params["second_bed"] = p.get("second_bed") is not None
        if m is not None:
            try:
                s.keyframes = keyframe_displacements(d, out, m.get("reference_frame"))
            except Exception as exc:
                log.warning("%s: keyframe displacement not scored (%s)", name, exc)
        if kind == "seed":
            scores.append(s)
        else:
            named_scores[name] = s
        log.info("%s: %s", name, s.status)
    if progress:
        progress("done", 1.0)
    return scores, named_scores


def default_cache() -> Path:
    return Path(os.environ.get("WOUNDVIEW_BENCH_CACHE", Path.home() / ".cache" / "woundview" / "bench-family"))


def member_lines(scores: Sequence[MemberScore]) -> str:
    """One line per member: status, the numbers ok but outside tolerance, and the worst keyframe."""
    out = ["| member | status | ok but outside | not ok but within | worst keyframe |", "|---|---|---|---|---|"]
    for s in scores:
        bad = [k for k, c in s.numbers.items() if c.get("judged", True) and c["ok"] and not c["within"]]
        wno = [k for k, c in s.numbers.items() if c.get("judged", True) and c["within"] and not c["ok"]]
        kf = s.keyframes.get("worst_mm") if s.keyframes else None
        out.append(
            f"| {s.member} | {s.status} | {', '.join(bad) or '—'} | {len(wno)} | "
            f"{'—' if kf is None else f'{kf:.2f} mm'} |"
        )
    return "\n".join(out)


def now() -> float:
    return time.time()
