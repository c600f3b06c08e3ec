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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ..types import MEASUREMENT_KEYS

ProgressFn = Callable[[str, float], None]

PRESETS = ("pis3", "pis4", "sd", "heel", "flat")
RELATIVE = ("perimeter_mm", "area_mm2", "mean_depth_mm", "volume_mm3")
#: the issue's targets (ground-truth masks, 4 keyframes): % for RELATIVE keys, mm otherwise
TARGETS = {"perimeter_mm": 3.0, "area_mm2": 2.0, "box_length_mm": 1.0, "box_width_mm": 1.0, "box_depth_mm": 1.0,
           "length_mm": 1.5, "width_mm": 1.5, "max_depth_mm": 0.5, "mean_depth_mm": None, "volume_mm3": 5.0}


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


def _measure_command(capture_dir: Path, out_dir: Path, timeout_s: float, *, model: bool = False
                     ) -> tuple[dict | None, float, float, str]:
    """Run ``woundview measure`` in a fresh process → (measurements.json, wall s, child CPU s, note).

    ``model``: without ``--masks`` (the shipped segmentation model makes the masks).
    """
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    masks = [] if model else ["--masks", str(capture_dir / "gt" / "masks")]
    r = subprocess.run([sys.executable, "-m", "woundview", "measure", str(capture_dir), *masks,
                        "--out", str(out_dir), "--json"], capture_output=True, text=True, timeout=timeout_s)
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
    from ..measurement import measure_wound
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
    views = [KeyframeView(k.index, cap.frame_by_index(k.index).depth_m, np.asarray(masks[k.index], bool),
                          k.T_reference_keyframe) for k in kfs if k.kept and k.index in masks]
    if not views:
        return None, time.perf_counter() - t, time.process_time() - c, "no keyframe kept"
    tr = transfer_labels(mesh, views, cap.intrinsics)
    m = measure_wound(mesh, tr.labels, transfer=tr).measurements
    note = "" if len(views) == len(kfs) else f"{len(kfs) - len(views)} keyframe(s) dropped"
    d = m.to_dict()
    return d, time.perf_counter() - t, time.process_time() - c, note


def bench_preset(preset: str, *, frames: int = 40, seed: int = 0, workdir: Path, baseline: bool = True,
                 model: bool = False, timeout_s: float = 600.0, progress: ProgressFn | None = None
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
    rows.append(MeasureRow(preset, "woundview measure", {} if d is None else errors_against(d, gt),
                           "" if d is None else d["quality"]["status"], wall, cpu, note))
    if model:
        if progress:
            progress(f"{preset}: woundview measure, model masks", 0.55)
        d, wall, cpu, note = _measure_command(cap_dir, workdir / f"{preset}_model_out", timeout_s, model=True)
        if d is not None and d["quality"]["reasons"]:
            note = "; ".join(d["quality"]["reasons"])
        rows.append(MeasureRow(preset, "woundview measure, model masks", {} if d is None else errors_against(d, gt),
                               "" if d is None else d["quality"]["status"], wall, cpu, note))
    if baseline:
        if progress:
            progress(f"{preset}: open3d out of the box", 0.7)
        try:
            d, wall, cpu, note = _out_of_the_box(cap_dir)
        except Exception as exc:  # noqa: BLE001 — a benchmark reports a failed method and goes on
            d, wall, cpu, note = None, float("nan"), float("nan"), f"failed: {exc}"
        rows.append(MeasureRow(preset, "open3d out of the box", {} if d is None else errors_against(d, gt),
                               "" if d is None else d["quality"]["status"], wall, cpu, note))
    return rows


def run_measure_benchmark(presets: Sequence[str] = PRESETS, *, workdir: str | Path | None = None,
                          **options) -> list[MeasureRow]:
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
    head = ("| preset | method | " + " | ".join(f"{short[k]} ({units[k]})" for k in MEASUREMENT_KEYS)
            + " | status | wall (s) | CPU (s) |")
    lines = [head, "|" + "---|" * (len(MEASUREMENT_KEYS) + 5),
             "| target | | " + " | ".join("" if TARGETS[k] is None else f"±{TARGETS[k]:g}" for k in MEASUREMENT_KEYS)
             + " | | 5 (40 frames) | |"]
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
        lines.append(f"| {r.preset} | {r.method}{' (' + r.note + ')' if r.note else ''} | " + " | ".join(cells)
                     + f" | {r.status} | {r.wall_s:.2f} | {r.cpu_s:.2f} |")
    return "\n".join(lines)


def run_and_report(presets: Sequence[str], *, command: str, **options) -> str:
    """Run the benchmark and return the Markdown report: the table, what it means, the machine and its load."""
    from . import machine

    before = machine()
    rows = run_measure_benchmark(presets, **options)
    after = machine()
    return (f"{format_table(rows)}\n\nCommand: `{command}`. Errors against gt/measurements.json (ground-truth masks "
            f"unless the method says model masks, whose note gives the quality's reasons; 4 keyframes); bold = "
            f"outside the issue's target (set for ground-truth masks). `woundview measure` wall/CPU = the command "
            f"in a fresh process (imports included); the baseline's = its stages in this process. Machine: "
            f"{before['cpu']}, {before['cores']} cores, Python {before['python']}; 1-minute load "
            f"{before.get('load_1min', '?')} before and {after.get('load_1min', '?')} after.\n")
