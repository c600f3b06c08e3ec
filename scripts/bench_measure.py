"""Time and score the whole ``woundview measure`` run on every phantom preset, beside Open3D out of the box.

    python scripts/bench_measure.py [--presets pis3,pis4,sd,heel,flat] [--frames 40] [--seed 0]
                                    [--no-baseline] [--model] [--out FILE.md] [--workdir DIR]

The same command as ``woundview bench measure`` (this script runs it, options and all).

Prints a Markdown table (see woundview/bench/measure.py for what each column is) and the machine it
ran on with its load before and after: on shared cores compare the CPU column, or ratios from one run.
``--model`` adds a row per preset measured with the shipped segmentation model's masks (no --masks).
"""

from __future__ import annotations

import sys


def main(argv=None) -> int:
    from woundview.cli.bench import bench_measure

    args = sys.argv[1:] if argv is None else list(argv)
    return bench_measure.main(args, prog_name="bench_measure.py")


if __name__ == "__main__":
    sys.exit(main())
