"""Measurement benchmark: the whole ``measure`` command on every phantom preset, scored against ground truth.

For each preset the phantom is rendered and written (40 frames, seed 0, like ``woundview phantom``),
then timed and scored two ways, both with the phantom's ground-truth masks:

* ``woundview measure`` — the command itself in a fresh process (``python -m woundview measure DIR
  --masks DIR/gt/masks --out OUT --json``): its wall time from start to results written, imports
  included (the issue's ≤ 5 s target), and the CPU seconds it used (user + sys of the child: on
  shared cores the wall time depends on the neighbours, the CPU time much less);
* ``open3d out of the box`` — the yardstick of :mod:`woundview.bench.reconstruct`: legacy Open3D
  hybrid odometry from each keyframe straight to the reference from the identity, untrimmed Poisson
  depth 9, then the same label transfer and measurements (in this process, so its seconds are the
  stages', not a command's).

Each measurement's error is against ``gt/measurements.json``: relative (%) for perimeter, area,
mean depth and volume, in mm for the box extents, length, width and max depth — the issue's targets
are given beside them in the table.
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..progress import ProgressFn
from ..types import MEASUREMENT_KEYS

PRESETS = ("pis3", "pis4", "sd", "heel", "flat")
RELATIVE = ("perimeter_mm", "area_mm2", "mean_depth_mm", "volume_mm3")
#: the issue's targets (ground-truth masks, 4 keyframes): % for RELATIVE keys, mm otherwise
TARGETS = {
    "perimeter_mm": 3.0,
    "area_mm2": 2.0,
    "box_length_mm": 1.0,
    "box_width_mm": 1.0,
    "box_depth_mm": 1.0,
    "length_mm": 1.5,
    "width_mm": 1.5,
    "max_depth_mm": 0.5,
    "mean_depth_mm": None,
    "volume_mm3": 5.0,
}


@dataclass
class MeasureRow:
    preset: str
    method: str  # "woundview measure" | "open3d out of the box"
    errors: dict[str, float | None] = field(default_factory=dict)  # % (RELATIVE) or mm
    status: str = ""
    wall_s: float = float("nan")
    cpu_s: float = float("nan")
    note: str = ""


def errors_against(values: dict, gt: dict) -> dict[str, float | None]:
    """Signed errors of a measurements dict against the ground truth: % for RELATIVE keys, else mm."""
    out: dict[str, float | None] = {}
    for k in MEASUREMENT_KEYS:
        v, g = values.get(k), gt.get(k)
        if v is None or g is None:
            out[k] = None
        elif k in RELATIVE:
            out[k] = None if g == 0 else 100.0 * (v - g) / g
        else:
            out[k] = v - g
    return out


def _measure_command(
    capture_dir: Path, out_dir: Path, timeout_s: float, *, model: bool = False
) -> tuple[dict | None, float, float, str]:
    """Run ``woundview measure`` in a fresh process → (measurements.json, wall s, child CPU s, note).

    ``model``: without ``--masks`` (the shipped segmentation model makes the masks).
    """
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    masks = [] if model else ["--masks", str(capture_dir / "gt" / "masks")]
    r = subprocess.run(
        [sys.executable, "-m", "woundview", "measure", str(capture_dir), *masks, "--out", str(out_dir), "--json"],
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if r.returncode not in (0, 1) or not r.stdout.strip():
        # the command's own "error: …" line (a message can span lines; its last line alone may read ")")
        lines = r.stderr.strip().splitlines()
        msg = next((ln for ln in reversed(lines) if ln.startswith("error:")), lines[-1] if lines else "")
        return None, wall, cpu, f"exit {r.returncode}: {msg}"
    return json.loads(r.stdout), wall, cpu, ""


def _out_of_the_box(capture_dir: Path) -> tuple[dict | None, float, float, str]:
    """The Open3D-out-of-the-box reconstruction, then our transfer + measurements → (values, wall, CPU, note)."""
    from ..fusion import fuse_keyframes
    from ..keyframes import select_keyframes
    from ..measure import measure_wound
    from ..meshing import PoissonOptions, mesh_points
    from ..sources import read_capture
    from ..sources.folder import load_masks_dir
    from ..transfer import KeyframeView, transfer_labels
    from .reconstruct import legacy_keyframes

    cap = read_capture(capture_dir)
    masks = load_masks_dir(capture_dir / "gt" / "masks", cap.frames)
    t, c = time.perf_counter(), time.process_time()
    pos = select_keyframes(cap, 4, masks=masks).positions
    kfs = legacy_keyframes(cap, pos)
    cloud = fuse_keyframes(cap, list(zip(pos, kfs)), masks=masks)
    mesh = mesh_points(cloud.points_m, cloud.colors, "poisson", options=PoissonOptions(depth=9, trim=False)).mesh
    views = [
        KeyframeView(
            k.index, cap.frame_by_index(k.index).depth_m, np.asarray(masks[k.index], bool), k.T_reference_keyframe
        )
        for k in kfs
        if k.kept and k.index in masks
    ]
    if not views:
        return None, time.perf_counter() - t, time.process_time() - c, "no keyframe kept"
    tr = transfer_labels(mesh, views, cap.intrinsics)
    m = measure_wound(mesh, tr.labels, transfer=tr).measurements
    note = "" if len(views) == len(kfs) else f"{len(kfs) - len(views)} keyframe(s) dropped"
    d = m.to_dict()
    return d, time.perf_counter() - t, time.process_time() - c, note


def bench_preset(
    preset: str,
    *,
    frames: int = 40,
    seed: int = 0,
    workdir: Path,
    baseline: bool = True,
    model: bool = False,
    timeout_s: float = 600.0,
    progress: ProgressFn | None = None,
) -> list[MeasureRow]:
    """The rows of one preset: ``woundview measure`` with the ground-truth masks, with the model's
    masks too when ``model``, and the Open3D-out-of-the-box yardstick when ``baseline``."""
    from ..phantom import write_phantom

    cap_dir = workdir / preset
    if progress:
        progress(f"{preset}: rendering", 0.0)
    write_phantom(cap_dir, preset=preset, frames=frames, seed=seed)
    gt = json.loads((cap_dir / "gt" / "measurements.json").read_text())
    rows = []
    if progress:
        progress(f"{preset}: woundview measure", 0.4)
    d, wall, cpu, note = _measure_command(cap_dir, workdir / f"{preset}_out", timeout_s)
    rows.append(
        MeasureRow(
            preset,
            "woundview measure",
            {} if d is None else errors_against(d, gt),
            "" if d is None else d["quality"]["status"],
            wall,
            cpu,
            note,
        )
    )
    if model:
        if progress:
            progress(f"{preset}: woundview measure, model masks", 0.55)
        d, wall, cpu, note = _measure_command(cap_dir, workdir / f"{preset}_model_out", timeout_s, model=True)
        if d is not None and d["quality"]["reasons"]:
            note = "; ".join(d["quality"]["reasons"])
        rows.append(
            MeasureRow(
                preset,
                "woundview measure, model masks",
                {} if d is None else errors_against(d, gt),
                "" if d is None else d["quality"]["status"],
                wall,
                cpu,
                note,
            )
        )
    if baseline:
        if progress:
            progress(f"{preset}: open3d out of the box", 0.7)
        try:
            d, wall, cpu, note = _out_of_the_box(cap_dir)
        except Exception as exc:
            d, wall, cpu, note = None, float("nan"), float("nan"), f"failed: {exc}"
        rows.append(
            MeasureRow(
                preset,
                "open3d out of the box",
                {} if d is None else errors_against(d, gt),
                "" if d is None else d["quality"]["status"],
                wall,
                cpu,
                note,
            )
        )
    return rows


def run_measure_benchmark(
    presets: Sequence[str] = PRESETS, *, workdir: str | Path | None = None, **options
) -> list[MeasureRow]:
    rows: list[MeasureRow] = []
    with tempfile.TemporaryDirectory(prefix="woundview-bench-measure-") as tmp:
        wd = Path(workdir) if workdir is not None else Path(tmp)
        wd.mkdir(parents=True, exist_ok=True)
        for p in presets:
            rows += bench_preset(p, workdir=wd, **options)
    return rows


def format_table(rows: Sequence[MeasureRow]) -> str:
    """A Markdown table: one row per (preset, method), signed errors, seconds."""
    short = {k: k.replace("_mm2", "").replace("_mm3", "").replace("_mm", "") for k in MEASUREMENT_KEYS}
    units = {k: "%" if k in RELATIVE else "mm" for k in MEASUREMENT_KEYS}
    head = (
        "| preset | method | "
        + " | ".join(f"{short[k]} ({units[k]})" for k in MEASUREMENT_KEYS)
        + " | status | wall (s) | CPU (s) |"
    )
    lines = [
        head,
        "|" + "---|" * (len(MEASUREMENT_KEYS) + 5),
        "| target | | "
        + " | ".join("" if TARGETS[k] is None else f"±{TARGETS[k]:g}" for k in MEASUREMENT_KEYS)
        + " | | 5 (40 frames) | |",
    ]
    for r in rows:
        if r.note and not r.errors:
            lines.append(f"| {r.preset} | {r.method} | {r.note} |" + " |" * (len(MEASUREMENT_KEYS) + 2))
            continue
        cells = []
        for k in MEASUREMENT_KEYS:
            e = r.errors.get(k)
            if e is None:
                cells.append("—")
                continue
            miss = TARGETS[k] is not None and abs(e) > TARGETS[k]
            cells.append(f"**{e:+.2f}**" if miss else f"{e:+.2f}")
        lines.append(
            f"| {r.preset} | {r.method}{' (' + r.note + ')' if r.note else ''} | "
            + " | ".join(cells)
            + f" | {r.status} | {r.wall_s:.2f} | {r.cpu_s:.2f} |"
        )
    return "\n".join(lines)


def run_and_report(presets: Sequence[str], *, command: str, **options) -> str:
    """Run the benchmark and return the Markdown report: the table, what it means, the machine and its load."""
    from . import machine

    before = machine()
    rows = run_measure_benchmark(presets, **options)
    after = machine()
    return (
        f"{format_table(rows)}\n\nCommand: `{command}`. Errors against gt/measurements.json (ground-truth masks "
        f"unless the method says model masks, whose note gives the quality's reasons; 4 keyframes); bold = "
        f"outside the issue's target (set for ground-truth masks). `woundview measure` wall/CPU = the command "
        f"in a fresh process (imports included); the baseline's = its stages in this process. Machine: "
        f"{before['cpu']}, {before['cores']} cores, Python {before['python']}; 1-minute load "
        f"{before.get('load_1min', '?')} before and {after.get('load_1min', '?')} after.\n"
    )


# --------------------------------------------------------------------------- CPU time beside other trees


@dataclass
class CpuRow:
    capture: str
    masks: str  # "model" | "gt"
    tree: str  # "this tree" or the baseline's path
    cpu_s: list[float] = field(default_factory=list)  # one per repeat (user + sys of the child)
    wall_s: list[float] = field(default_factory=list)
    area_mm2: list = field(default_factory=list)
    note: str = ""


def _tree_root(tree: Path | None) -> Path:
    return Path(__file__).resolve().parents[2] if tree is None else Path(tree).resolve()


def _tree_env(tree: Path | None) -> dict:
    """The environment of a ``measure`` child that imports woundview from ``tree`` (None: this one).

    The child also runs in the tree's root: ``python -m`` puts its working folder before PYTHONPATH."""
    import os

    env = dict(os.environ)
    root = _tree_root(tree)
    env["PYTHONPATH"] = str(root) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _tree_check(tree: Path | None) -> str:
    """Where the child really imports woundview from (a wrong PYTHONPATH would time the wrong code)."""
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            "import woundview, os; print(os.path.dirname(os.path.dirname(os.path.abspath(woundview.__file__))))",
        ],
        env=_tree_env(tree),
        cwd=_tree_root(tree),
        capture_output=True,
        text=True,
        timeout=120,
    )
    return r.stdout.strip()


def _cpu_of_measure(
    capture_dir: Path, out_dir: Path, tree: Path | None, masks: str, timeout_s: float
) -> tuple[float, float, float | None, str]:
    """One ``measure`` in a fresh process of ``tree`` → (CPU s = child user + sys, wall s, area, note)."""
    capture_dir, out_dir = Path(capture_dir).resolve(), Path(out_dir).resolve()
    args = ["--masks", str(capture_dir / "gt" / "masks")] if masks == "gt" else []
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    r = subprocess.run(
        [sys.executable, "-m", "woundview", "measure", str(capture_dir), *args, "--out", str(out_dir), "--json"],
        env=_tree_env(tree),
        cwd=_tree_root(tree),
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    try:
        area = json.loads(r.stdout).get("area_mm2")
    except (json.JSONDecodeError, AttributeError):
        lines = r.stderr.strip().splitlines()
        return cpu, wall, None, f"exit {r.returncode}: {lines[-1] if lines else ''}"
    return cpu, wall, area, ""


def compare_cpu(
    captures: Sequence[Path],
    baselines: Sequence[Path],
    *,
    masks: Sequence[str] = ("model",),
    repeats: int = 3,
    workdir: Path,
    timeout_s: float = 900.0,
    progress: ProgressFn | None = None,
) -> list[CpuRow]:
    """Process CPU time of ``woundview measure`` of each capture with this tree and each baseline tree.

    Every repeat runs each tree once in turn (interleaved), so that a change in the machine's load falls on all
    of them alike: on shared cores compare the ratios of one run, not seconds across runs.
    """
    trees: list[Path | None] = [None, *[Path(b) for b in baselines]]
    rows = []
    for cap in captures:
        for m in masks:
            rows += [CpuRow(Path(cap).name, m, "this tree" if t is None else str(t)) for t in trees]
    total = len(rows) * repeats
    done = 0
    for rep in range(repeats):
        for row_i in range(0, len(rows), len(trees)):
            for k, tree in enumerate(trees):
                row = rows[row_i + k]
                cap = next(Path(c) for c in captures if Path(c).name == row.capture)
                if progress:
                    progress(f"{row.capture} ({row.masks} masks): {row.tree}, run {rep + 1}", done / total)
                out = workdir / f"cpu-{row.capture}-{row.masks}-{k}"
                cpu, wall, area, note = _cpu_of_measure(cap, out, tree, row.masks, timeout_s)
                row.cpu_s.append(cpu)
                row.wall_s.append(wall)
                row.area_mm2.append(area)
                row.note = row.note or note
                done += 1
    return rows


def format_cpu_table(rows: Sequence[CpuRow]) -> str:
    """Markdown: per capture and masks, each tree's CPU seconds (every repeat, median) and its ratio to this tree."""
    lines = [
        "| capture | masks | tree | CPU s (each run) | median CPU s | / this tree | median wall s | area mm² |",
        "|---|---|---|---|---|---|---|---|",
    ]
    mine: dict[tuple[str, str], float] = {}
    for r in rows:
        med = float(np.median(r.cpu_s)) if r.cpu_s else float("nan")
        if r.tree == "this tree":
            mine[(r.capture, r.masks)] = med
        base = mine.get((r.capture, r.masks), float("nan"))
        areas = sorted({a for a in r.area_mm2 if a is not None})
        area = ", ".join(f"{a:.4f}" for a in areas) if areas else (r.note or "—")
        lines.append(
            f"| {r.capture} | {r.masks} | {r.tree} | {' / '.join(f'{c:.2f}' for c in r.cpu_s)} | {med:.2f} | "
            f"{med / base:.2f} | {float(np.median(r.wall_s)):.1f} | {area} |"
        )
    return "\n".join(lines)


def run_cpu_comparison(
    captures: Sequence[Path] | None,
    baselines: Sequence[Path],
    *,
    command: str,
    presets: Sequence[str] = ("pis4",),
    frames: int = 40,
    seed: int = 0,
    masks: Sequence[str] = ("model",),
    repeats: int = 3,
    workdir: str | Path | None = None,
    progress: ProgressFn | None = None,
) -> str:
    """Render the presets (unless ``captures`` are given), time ``measure`` on each tree, return the report."""
    from . import machine

    with tempfile.TemporaryDirectory(prefix="woundview-bench-cpu-") as tmp:
        wd = Path(workdir) if workdir is not None else Path(tmp)
        wd.mkdir(parents=True, exist_ok=True)
        caps = [Path(c) for c in captures] if captures else []
        if not caps:
            from ..phantom import write_phantom

            for p in presets:
                if progress:
                    progress(f"{p}: rendering {frames} frames", 0.0)
                write_phantom(wd / f"{p}-f{frames}", preset=p, frames=frames, seed=seed)
                caps.append(wd / f"{p}-f{frames}")
        where = {"this tree": _tree_check(None), **{str(b): _tree_check(Path(b)) for b in baselines}}
        for (name, got), tree in zip(where.items(), [None, *baselines]):
            if got != str(_tree_root(None if tree is None else Path(tree))):
                from ..errors import InputError

                raise InputError(
                    f"{name}: a measure child there imports woundview from {got or 'nowhere'!r}, "
                    f"not from {_tree_root(None if tree is None else Path(tree))}"
                )
        before = machine()
        rows = compare_cpu(caps, baselines, masks=masks, repeats=repeats, workdir=wd, progress=progress)
        after = machine()
    trees = "; ".join(f"{k}: {v}" for k, v in where.items())
    return (
        f"{format_cpu_table(rows)}\n\nCommand: `{command}`. CPU s = user + system time of the `woundview measure` "
        f"child process (resource.getrusage), imports included; the trees run interleaved, {repeats} time(s) "
        f"each. woundview imported from: {trees}. Machine: {before['cpu']}, {before['cores']} cores, Python "
        f"{before['python']}; 1-minute load {before.get('load_1min', '?')} before and "
        f"{after.get('load_1min', '?')} after (on shared cores compare the ratios).\n"
    )
