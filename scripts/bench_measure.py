"""Time and score the whole ``woundview measure`` run on every phantom preset, beside Open3D out of the box.

    python scripts/bench_measure.py [--presets pis3,pis4,sd,heel,flat] [--frames 40] [--seed 0]
                                    [--no-baseline] [--out FILE.md] [--workdir DIR]

Prints a Markdown table (see woundview/bench/measure.py for what each column is) and the machine it
ran on with its load before and after: on shared cores compare the CPU column, or ratios from one run.
A script rather than a ``woundview bench measure`` subcommand so that woundview/cli/bench.py (owned
by the reconstruction work) is not edited; the module is ready for a subcommand.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv=None) -> int:
    from woundview.bench import machine
    from woundview.bench.measure import PRESETS, format_table, run_measure_benchmark

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-baseline", action="store_true", help="leave out the Open3D-out-of-the-box rows")
    ap.add_argument("--out", type=Path, default=None, help="also write the table to this Markdown file")
    ap.add_argument("--workdir", type=Path, default=None, help="keep the rendered phantoms and outputs here")
    a = ap.parse_args(argv)
    presets = [p.strip() for p in a.presets.split(",") if p.strip()]
    before = machine()
    rows = run_measure_benchmark(presets, workdir=a.workdir, frames=a.frames, seed=a.seed,
                                 baseline=not a.no_baseline,
                                 progress=lambda msg, f: print(msg, file=sys.stderr, flush=True))
    after = machine()
    text = (f"{format_table(rows)}\n\nErrors against gt/measurements.json (ground-truth masks, 4 keyframes); "
            f"bold = outside the issue's target. `woundview measure` wall/CPU = the command in a fresh process "
            f"(imports included); the baseline's = its stages in this process. Machine: {before['cpu']}, "
            f"{before['cores']} cores, Python {before['python']}; 1-minute load {before.get('load_1min', '?')} "
            f"before and {after.get('load_1min', '?')} after.\n")
    print(text)
    if a.out:
        a.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
