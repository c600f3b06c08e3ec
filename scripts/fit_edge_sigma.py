#!/usr/bin/env python
"""Fit a segmentation model's ``edge_sigma_scale`` (each outline number's edge 1σ scale) on phantom family members.

    woundview bench family --seeds 2000-2059 --masks model --model M.onnx --named '' --workdir RUNS/model --json RUNS/model.json
    woundview bench family --seeds 2000-2059 --masks gt --named '' --workdir RUNS/gt --json RUNS/gt.json
    python scripts/fit_edge_sigma.py RUNS/model RUNS/gt [--coverage 0.9545] [--step 0.05]

The segmentation's *share* of a number is the member measured with the model's masks less the same member
measured with its given (true) masks: what the masks alone moved.  Each member's stored segmentation 1σ term
(``uncertainty_terms.segmentation``, made with the scales the run's model description had, or
``EDGE_RAMP_SCALE``) is rescaled; per number the scale is the smallest multiple of ``--step`` whose 2σ covers
the share on at least ``--coverage`` of the members.  Prints the scales as the description's JSON and, per
number, the share and truth 2σ coverage (%) with them and with the run's own.  Use tuning seeds only.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from woundview.seg_uncertainty import EDGE_RAMP_SCALE, OUTLINE_KEYS  # noqa: E402


def _members(folder: Path) -> dict[str, dict]:
    out = {}
    for p in sorted(folder.glob("*/measurements.json")):
        out[p.parent.name.rsplit("-", 1)[0]] = json.loads(p.read_text())  # family-2000-f40-model → family-2000-f40
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model_runs", type=Path, help="bench family --masks model's WORKDIR")
    ap.add_argument("given_runs", type=Path, help="bench family --masks gt's WORKDIR (same seeds and frames)")
    ap.add_argument("--truth", type=Path, default=None, help="the model run's --json, for the truth coverage")
    ap.add_argument("--coverage", type=float, default=0.9545)
    ap.add_argument("--step", type=float, default=0.05)
    a = ap.parse_args()
    model, given = _members(a.model_runs), _members(a.given_runs)
    pairs = [(k, model[k], given[k]) for k in sorted(model) if k in given]
    if not pairs:
        print(f"no member measured in both {a.model_runs} and {a.given_runs}", file=sys.stderr)
        return 2
    truth = {}
    if a.truth:
        for m in json.loads(a.truth.read_text())["members"]:
            truth[m["member"]] = m["numbers"]
    scales, report = {}, {}
    for n in OUTLINE_KEYS:
        rows = []
        for name, M, G in pairs:
            s = (M.get("uncertainty_terms") or {}).get("segmentation", {}).get(n)
            if not s or M.get(n) is None or G.get(n) is None:
                continue
            had = (next(iter((M.get("segmentation") or {}).values()), {}).get("edge") or {}).get("scale", {})
            rows.append((abs(M[n] - G[n]) / s * had.get(n, EDGE_RAMP_SCALE), s, had.get(n, EDGE_RAMP_SCALE), name))
        if not rows:
            continue
        need = math.ceil(a.coverage * len(rows))
        r = sorted(x[0] for x in rows)[need - 1] / 2.0  # the scale whose 2σ just covers `need` members
        k = math.ceil(round(r / a.step, 9)) * a.step
        scales[n] = round(k, 4)
        share = sum(x[0] <= 2 * k for x in rows) / len(rows)
        cov = []
        for _ratio, s, had, name in rows:
            x = truth.get(name.rsplit("-", 1)[0], {}).get(n)
            if x and x.get("sigma") is not None and x.get("error") is not None:
                other = max(x["sigma"] ** 2 - s**2, 0.0)
                cov.append(abs(x["error"]) <= 2 * math.sqrt(other + (s * k / had) ** 2))
        report[n] = (len(rows), 100 * share, 100 * sum(cov) / len(cov) if cov else float("nan"))
    print(json.dumps({"edge_sigma_scale": scales}, indent=2))
    for n, (count, share, cov) in report.items():
        print(f"{n}: {count} members, share within 2σ {share:.0f} %, truth within 2σ {cov:.0f} %", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
