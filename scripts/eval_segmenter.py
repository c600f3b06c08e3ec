#!/usr/bin/env python
"""Dice and IoU of a segmentation model on the held-out FUSeg split, with onnxruntime only.

    python scripts/eval_segmenter.py                       # the shipped model, segment's defaults
    python scripts/eval_segmenter.py --crop none --crop auto --model my.onnx

Figures are means over images of the per-image Dice 2|P∩G|/(|P|+|G|) and IoU
|P∩G|/|P∪G| (1 where both masks are empty), computed on each image at its own
512×512 resolution against ``labels/ID.png`` (> 127 = wound).  The held-out ids
are ``scripts/segmenter_val_split.txt`` (never trained on).  Also prints the mean
time of one ``segment`` call and of one bare model run at the input size.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from woundview.segmentation import Segmenter, read_rgb_image  # noqa: E402


def dice_iou(pred: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    inter = np.count_nonzero(pred & gt)
    tot = np.count_nonzero(pred) + np.count_nonzero(gt)
    union = np.count_nonzero(pred | gt)
    return (1.0 if tot == 0 else 2.0 * inter / tot), (1.0 if union == 0 else inter / union)


def main() -> None:
    import cv2

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "fuseg-train")
    ap.add_argument("--model", type=Path, default=None, help="ONNX model (default: the shipped one)")
    ap.add_argument("--split", type=Path, default=ROOT / "scripts" / "segmenter_val_split.txt")
    ap.add_argument("--crop", action="append", default=None, help="auto (default) and/or none; repeatable")
    ap.add_argument("--limit", type=int, default=None, help="first N held-out images only")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args()
    cv2.setNumThreads(2)

    ids = args.split.read_text().split()[: args.limit]
    seg = Segmenter(args.model)
    crops = args.crop or ["auto"]
    res: dict[str, dict] = {}
    for crop in crops:
        d, j, t, passes = [], [], [], []
        for i in ids:
            rgb = read_rgb_image(args.data / "images" / f"{i}.jpg")
            gt = cv2.imread(str(args.data / "labels" / f"{i}.png"), cv2.IMREAD_GRAYSCALE) > 127
            t0 = time.perf_counter()
            r = seg.segment(rgb, crop=crop, name=i)
            t.append(time.perf_counter() - t0)
            passes.append(r.passes)
            a, b = dice_iou(r.mask, gt)
            d.append(a)
            j.append(b)
        res[crop] = {"images": len(ids), "dice_mean": float(np.mean(d)), "iou_mean": float(np.mean(j)),
                     "dice_median": float(np.median(d)), "dice_below_0.5": int(np.sum(np.array(d) < 0.5)),
                     "two_pass_fraction": float(np.mean(np.array(passes) > 1)),
                     "segment_s_mean": float(np.mean(t))}
    h, w = seg.spec.input_size
    x = np.random.default_rng(0).integers(0, 256, (h, w, 3), dtype=np.uint8)
    seg._run(x)
    t0 = time.perf_counter()
    for _ in range(10):
        seg._run(x)
    run_s = (time.perf_counter() - t0) / 10
    out = {"model": str(seg.path), "name": seg.spec.name, "version": seg.spec.version,
           "input_size": [h, w], "model_run_s": run_s, "results": res}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"model {seg.spec.name} {seg.spec.version} ({seg.path}), input {w}x{h}: "
          f"{1000 * run_s:.0f} ms per model run")
    for crop, r in res.items():
        print(f"crop={crop:5s} {r['images']} held-out images: Dice {r['dice_mean']:.4f} (median "
              f"{r['dice_median']:.4f}, {r['dice_below_0.5']} below 0.5)  IoU {r['iou_mean']:.4f}  "
              f"two-pass {100 * r['two_pass_fraction']:.0f} %  {1000 * r['segment_s_mean']:.0f} ms per image")


if __name__ == "__main__":
    main()
