#!/usr/bin/env python
"""Choose a segmentation model's threshold and edge handling, and fit its edge σ, on tuning data only.

    python scripts/tune_segmenter.py --model M.onnx --family CACHE --seeds 1000-1015 \\
        --fuseg-tune 60 --thresholds 0.3,0.4,0.5,0.6,0.7 --dilate 0,1,2 --json out.json

Every image is segmented once with ``segment``'s defaults (two passes, ``crop="auto"``); the
final probability map is then cut at each threshold (and the mask grown by each ``--dilate``
radius in pixels), cleaned as ``segment`` cleans, and scored against the ground truth: per-image
Dice and mask area / true area.  Also per image: the model's edge band
(:func:`woundview.seg_uncertainty.edge_statistics`) and the true outline offset
(A_model − A_true) / (P_true · R_true), relative to the equivalent radius R, which is what
:func:`woundview.seg_uncertainty.outline_sigma` must cover.

Data: phantom family members from a cache (``family-SEED-f40``: ``color/*.png``, ``gt/masks/*.png``;
every ``--every``-th frame) and/or FUSeg *training* images left out of training (``--fuseg-tune N``:
every 7th training id, the first N — never the held-out split).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from woundview.pipeline.measure import segmentation_confidence  # noqa: E402
from woundview.seg_uncertainty import edge_statistics  # noqa: E402
from woundview.segmentation import Segmenter, clean_mask, read_rgb_image  # noqa: E402


def seeds_arg(s: str) -> list[int]:
    out: list[int] = []
    for part in s.split(","):
        if "-" in part:
            a, b = part.split("-")
            out += list(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    return out


def samples(args) -> list[tuple[str, str, Path, Path]]:
    """(group, name, image path, mask path)."""
    out = []
    for s in seeds_arg(args.seeds or ""):
        d = Path(args.family) / f"family-{s}-f{args.frames}"
        fam = json.loads((d / "gt" / "family.json").read_text())
        frames = sorted((d / "color").glob("*.png"))[:: args.every]
        out += [
            (f"family:{fam.get('skin_tone', '?')}", f"family-{s}/{f.stem}", f, d / "gt" / "masks" / f.name)
            for f in frames
        ]
    if args.fuseg_tune:
        held = set((ROOT / "scripts" / "segmenter_val_split.txt").read_text().split())
        ids = sorted(p.stem for p in (args.data / "images").glob("*.jpg") if p.stem not in held)
        out += [
            ("fuseg-tune", i, args.data / "images" / f"{i}.jpg", args.data / "labels" / f"{i}.png")
            for i in ids[::7][: args.fuseg_tune]
        ]
    return out


def main() -> None:
    import cv2

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, default=None)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "fuseg-train")
    ap.add_argument(
        "--family",
        type=Path,
        required=True,
        help="the family cache of `woundview bench family --cache DIR` (family-SEED-fN folders)",
    )
    ap.add_argument("--seeds", default=None, help="family seeds, e.g. 1000-1015 (tuning seeds only)")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--every", type=int, default=8, help="every N-th frame of a member")
    ap.add_argument("--fuseg-tune", type=int, default=0, metavar="N")
    ap.add_argument("--thresholds", default=None, help="comma-separated; default: the model's")
    ap.add_argument("--dilate", default="0", help="comma-separated radii (px) the mask is grown by (negative: eroded)")
    ap.add_argument("--json", type=Path, default=None, help="write every per-image figure here")
    ap.add_argument("--threshold", type=float, default=None, help="the model's threshold for segment (override)")
    ap.add_argument("--detect-threshold", type=float, default=None, help="segment's first-pass detection threshold")
    ap.add_argument("--size", type=int, default=None, help="override the model's input size (square)")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    seg = Segmenter(args.model, detect_threshold=args.detect_threshold)
    if args.size:
        import dataclasses

        seg.spec = dataclasses.replace(seg.spec, input_size=(args.size, args.size))
    if args.threshold is not None:
        import dataclasses

        seg.spec = dataclasses.replace(seg.spec, threshold=args.threshold)
    ths = [float(t) for t in args.thresholds.split(",")] if args.thresholds else [seg.spec.threshold]
    dil = [int(v) for v in args.dilate.split(",")]
    rows = []
    for group, name, ip, mp in samples(args):
        rgb = read_rgb_image(ip)
        gt = cv2.imread(str(mp), cv2.IMREAD_GRAYSCALE) > 127
        r = seg.segment(rgb, crop="auto", name=name)
        A_t = int(gt.sum())
        row = {
            "group": group,
            "name": name,
            "true_area_px": A_t,
            "passes": r.passes,
            "edge": edge_statistics(r.mask, r.probability, threshold=seg.spec.threshold),
            # the quality rule's figure (pipeline.measure.segmentation_confidence, MeasureConfig.edge_band_limit)
            "edge_band": segmentation_confidence(r.mask, r.probability, threshold=seg.spec.threshold)["edge_band"],
            "cuts": {},
        }
        if A_t:
            cs, _ = cv2.findContours(gt.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            P_t = float(sum(cv2.arcLength(c, True) for c in cs))
            R_t = math.sqrt(A_t / math.pi)
        for t in ths:
            base = clean_mask(r.probability > t, seg.clean)[0] if r.probability is not None else r.mask
            for d in dil:
                m = base
                if d:
                    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(d) + 1, 2 * abs(d) + 1))
                    op = cv2.dilate if d > 0 else cv2.erode
                    m = op(base.astype(np.uint8), k) > 0
                inter, tot = int((m & gt).sum()), int(m.sum()) + A_t
                c = {"dice": 1.0 if tot == 0 else 2 * inter / tot, "area_px": int(m.sum())}
                if A_t:
                    c["area_ratio"] = c["area_px"] / A_t
                    c["offset_rel"] = (c["area_px"] - A_t) / P_t / R_t
                row["cuts"][f"t{t:g}_d{d}"] = c
        rows.append(row)
    keys = list(rows[0]["cuts"]) if rows else []
    groups = sorted({r["group"] for r in rows})
    print(f"model {seg.spec.name} {seg.spec.version}; {len(rows)} images")
    print("| group | cut | images | Dice mean | Dice median | area ratio median | area ratio p10–p90 |")
    print("|---|---|---|---|---|---|---|")
    for g in groups + ["family:all"]:
        rs = [r for r in rows if r["group"] == g or (g == "family:all" and r["group"].startswith("family"))]
        if not rs:
            continue
        for k in keys:
            d = np.array([r["cuts"][k]["dice"] for r in rs])
            a = np.array([r["cuts"][k]["area_ratio"] for r in rs if "area_ratio" in r["cuts"][k]])
            print(
                f"| {g} | {k} | {len(rs)} | {d.mean():.4f} | {np.median(d):.4f} | "
                f"{np.median(a) if len(a) else float('nan'):.3f} | "
                f"{np.percentile(a, 10) if len(a) else float('nan'):.3f}–"
                f"{np.percentile(a, 90) if len(a) else float('nan'):.3f} |"
            )
    if args.json:
        args.json.write_text(json.dumps({"model": str(seg.path), "version": seg.spec.version, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
