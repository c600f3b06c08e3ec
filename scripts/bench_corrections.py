"""Benchmark: correction → new version and reopen → numbers, in the app's controller with the real pipeline.

    python scripts/bench_corrections.py [--preset pis4] [--frames 40] [--repeats 3] [--capture DIR] [--json FILE]

Renders a phantom (or reads ``--capture``), measures it as the app does (``default_pipeline()``, the
shipped segmentation model), then times, each ``--repeats`` times:

* **correction**: a tap on the reference keyframe's image that adds the region grown from it (a pixel of wound
  bed just outside the model's outline) — the preview (region growing, transfer + measurement, the model's edge
  band on the edited edge) and Apply, until the new version is the one shown;
* **save**: every version into a fresh records store (SQLite);
* **reopen**: ``reopen_visit`` of that visit until its numbers are shown (files copied out and checked, every
  version loaded and drawn as the app draws it).

Targets (issue 14): correction → new version ≤ 2 s, reopen → numbers ≤ 2 s.  It also prints the automatic and
the edited verdict (an edit never improves it by itself).  Not a test: run it with ``nice`` on a shared machine
and say so beside the figures.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _wound_pixel_outside(kf) -> tuple[int, int] | None:
    """A pixel just outside the mask's outline that looks like the wound (closer to its mean colour than to the
    skin's): where a nurse taps "Add region" for bed the model missed; else the nearest outside pixel."""
    import cv2

    m = np.asarray(kf.mask, bool)
    if not m.any():
        return None
    ring = (cv2.dilate(m.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0) & ~m
    lab = cv2.cvtColor(kf.color, cv2.COLOR_RGB2LAB).astype(float)
    wound, skin = lab[m].mean(0), lab[ring].mean(0) if ring.any() else lab[~m].mean(0)
    vs, us = np.nonzero(ring)
    d = np.linalg.norm(lab[vs, us] - wound, axis=1) - np.linalg.norm(lab[vs, us] - skin, axis=1)
    i = int(np.argmin(d))
    return int(us[i]), int(vs[i])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="pis4")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--capture", type=Path, help="a capture folder instead of a rendered phantom")
    ap.add_argument("--json", type=Path, help="write the figures here too")
    args = ap.parse_args()

    from woundview.records import Actor
    from woundview.sources.folder import FolderSource
    from woundview.ui.controller import AppController, CaptureConfig
    from woundview.ui.pipeline import default_pipeline
    from woundview.ui.records import AppRecords

    work = Path(tempfile.mkdtemp(prefix="woundview-bench-corrections-"))
    if args.capture is None:
        from woundview.phantom import write_phantom

        t = time.perf_counter()
        cap_dir = write_phantom(work / "phantom", preset=args.preset, frames=args.frames, seed=0)
        print(f"rendered {args.preset} ({args.frames} frames) in {time.perf_counter() - t:.1f} s", file=sys.stderr)
    else:
        cap_dir = args.capture
    capture = FolderSource(cap_dir).read_capture()
    pipe = default_pipeline()
    nurse = Actor("bench", "operator", "local")
    figures: dict[str, list[float]] = {"correction_s": [], "remeasure_s": [], "save_s": [], "reopen_s": []}
    verdicts = []
    for r in range(args.repeats):
        records = AppRecords.open(work / f"data{r}")
        c = AppController(
            measure=pipe.measure,
            view=pipe.view,
            remeasure=pipe.remeasure,
            load=pipe.load,
            data_dir=work / f"data{r}",
            intrinsics=capture.intrinsics,
            replay=False,
            capture=CaptureConfig(max_frames=len(capture.frames) + 1),
            background=lambda fn: fn(),
            records=records,
        )
        assert c.start_capture("bench").ok
        for f in capture.frames:
            c.on_frame(f)
        t = time.perf_counter()
        c.finish_sweep()
        if c.stage != "result":
            print(f"measuring failed: {c.message}", file=sys.stderr)
            return 1
        if r == 0:
            print(f"sweep end → result {time.perf_counter() - t:.1f} s (the whole pipeline)", file=sys.stderr)
        auto = c.result.view.measurements
        ref = next(
            (k for k, kf in enumerate(c.result.view.keyframes) if kf.index == auto.extra.get("reference_frame")), 0
        )
        px = _wound_pixel_outside(c.result.view.keyframes[ref])
        if px is None:
            print("no outline in the reference keyframe to correct", file=sys.stderr)
            return 1
        t = time.perf_counter()
        reply = c.preview_at_pixel(ref, px[0], px[1], "add", nurse)
        if reply.ok:
            reply = c.apply_correction(nurse, confirm=True)
        dt = time.perf_counter() - t
        if not reply.ok:
            print(f"the correction was not applied: {reply.message}", file=sys.stderr)
            return 1
        figures["correction_s"].append(dt)
        figures["remeasure_s"].append(float(c.result.processing_s or 0.0))
        edited = c.result.view.measurements
        verdicts.append(
            {
                "automatic": auto.quality.status,
                "edited": edited.quality.status,
                "area_cm2": [round(auto.area_mm2 / 100, 3), round(edited.area_mm2 / 100, 3)],
                "edited_reasons": edited.quality.reasons,
            }
        )
        t = time.perf_counter()
        assert c.save("P-BENCH", f"w{r}", actor=nurse).ok, c.message
        figures["save_s"].append(time.perf_counter() - t)
        c2 = AppController(
            measure=pipe.measure,
            view=pipe.view,
            remeasure=pipe.remeasure,
            load=pipe.load,
            data_dir=work / f"data{r}",
            intrinsics=capture.intrinsics,
            replay=False,
            background=lambda fn: fn(),
            records=records,
        )
        t = time.perf_counter()
        reply = c2.reopen_saved(c.saved_visit)
        figures["reopen_s"].append(time.perf_counter() - t)
        if not reply.ok or not np.isclose(c2.result.view.measurements.area_mm2, edited.area_mm2, rtol=1e-6):
            print(f"reopen failed or showed other numbers: {reply.message}", file=sys.stderr)
            return 1
        records.close()
    out = {
        k: {"median": round(statistics.median(v), 3), "max": round(max(v), 3), "runs": [round(x, 3) for x in v]}
        for k, v in figures.items()
    }
    out["targets_s"] = {"correction_s": 2.0, "reopen_s": 2.0}
    out["verdicts"] = verdicts
    out["capture"] = str(cap_dir)
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
