"""Time and score the whole ``woundview measure`` run on every phantom preset, beside Open3D out of the box.

    python scripts/bench_measure.py [--presets pis3,pis4,sd,heel,flat] [--frames 40] [--seed 0]
                                    [--no-baseline] [--model] [--out FILE.md] [--workdir DIR]

The same as ``woundview bench measure``.

Prints a Markdown table (see woundview/bench/measure.py for what each column is) and the machine it
ran on with its load before and after: on shared cores compare the CPU column, or ratios from one run.
``--model`` adds a row per preset measured with the shipped segmentation model's masks (no --masks).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv=None) -> int:
    from woundview.bench.measure import PRESETS, run_and_report

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-baseline", action="store_true", help="leave out the Open3D-out-of-the-box rows")
    ap.add_argument("--model", action="store_true", help="also measure with the segmentation model's masks")
    ap.add_argument("--out", type=Path, default=None, help="also write the table to this Markdown file")
    ap.add_argument("--workdir", type=Path, default=None, help="keep the rendered phantoms and outputs here")
    a = ap.parse_args(argv)
    presets = [p.strip() for p in a.presets.split(",") if p.strip()]
    text = run_and_report(presets, command="python scripts/bench_measure.py " + " ".join(argv or sys.argv[1:]),
                          workdir=a.workdir, frames=a.frames, seed=a.seed, baseline=not a.no_baseline,
                          model=a.model, progress=lambda msg, f: print(msg, file=sys.stderr, flush=True))
    print(text)
    if a.out:
        a.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
