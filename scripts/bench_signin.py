"""Answer time of a sign-in for a known name with a wrong PIN vs a name that is no account (issue 13, line 1).

    python scripts/bench_signin.py [--n 8]

Both run the same key derivation (scrypt, N=2^15), so the time tells nothing about whether a name exists.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=8)
    args = ap.parse_args()
    from woundview.records import open_store

    with tempfile.TemporaryDirectory() as d, open_store(d) as s:
        s.create_operator("nurse1", "2468", "operator")
        s.sign_in("warm-up", "0000")
        known, unknown = [], []
        for i in range(args.n):
            t = time.perf_counter()
            s.sign_in("nurse1", f"{1000 + i}")
            known.append(time.perf_counter() - t)
            s.unlock_operator("nurse1")  # keep the back-off out of the figure
            t = time.perf_counter()
            s.sign_in(f"nobody{i}", f"{1000 + i}")
            unknown.append(time.perf_counter() - t)
    for what, xs in (("known name, wrong PIN", known), ("unknown name", unknown)):
        print(f"{what:22s} median {statistics.median(xs):.3f} s  (min {min(xs):.3f}, max {max(xs):.3f}, n={len(xs)})")


if __name__ == "__main__":
    main()
