#!/usr/bin/env python
"""Time a default ``segment`` of one colour frame (a benchmark, not a test: speed is never asserted in tests).

    python scripts/bench_segment.py                                  # the shipped model on a rendered pis4 frame
    python scripts/bench_segment.py --image FRAME.png --model default --model other.onnx

Prints, per model, the median wall time and the median CPU time of the process (``time.process_time``, all
threads) over ``--repeats`` calls after one warm-up.  On a shared machine the wall time is the load's; the CPU
time is what the call costs.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from woundview.segmentation import Segmenter, read_rgb_image  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--image", type=Path, default=None, help="a colour frame (default: pis4's first rendered frame)")
    ap.add_argument("--model", action="append", default=None, help="ONNX model or 'default'; repeatable")
    ap.add_argument("--repeats", type=int, default=12)
    args = ap.parse_args()
    if args.image is not None:
        img = read_rgb_image(args.image)
    else:
        from woundview.phantom import render_phantom

        img = render_phantom("pis4", frames=1, seed=0).capture.frames[0].color
    for m in args.model or ["default"]:
        seg = Segmenter(None if m == "default" else m)
        r = seg.segment(img)
        wall, cpu = [], []
        for _ in range(args.repeats):
            t, c = time.perf_counter(), time.process_time()
            r = seg.segment(img)
            wall.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        print(
            f"{seg.spec.name} {seg.spec.version} on {img.shape[1]}x{img.shape[0]}: wall median "
            f"{1000 * np.median(wall):.0f} ms (min {1000 * min(wall):.0f}), CPU median {1000 * np.median(cpu):.0f} ms, "
            f"{r.passes} passes, {r.area_px} wound px"
        )


if __name__ == "__main__":
    main()
