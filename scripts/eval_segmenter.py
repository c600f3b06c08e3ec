#!/usr/bin/env python
"""Dice and IoU of a segmentation model on the held-out FUSeg split, with onnxruntime only.

    python scripts/eval_segmenter.py                       # the shipped model, segment's defaults
    python scripts/eval_segmenter.py --crop none --crop auto --model my.onnx
    python scripts/eval_segmenter.py --phantom all --frames 6   # rendered phantom frames vs their gt masks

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
    ap.add_argument("--size", default=None, help="override the model's input_size, as H,W (fully convolutional models)")
    ap.add_argument(
        "--flip",
        choices=["on", "off"],
        default=None,
        help="mirror averaging on/off (default: as the model's description says, like segment)",
    )
    ap.add_argument(
        "--phantom",
        default=None,
        help="instead of FUSeg: render phantom preset(s) (a name, comma-separated names, or all) and "
        "score every frame against its ground-truth mask",
    )
    ap.add_argument("--frames", type=int, default=6, help="--phantom: frames rendered per preset")
    ap.add_argument("--skin", default="medium", help="--phantom: skin tone(s), comma-separated (light, medium, dark)")
    ap.add_argument("--threshold", type=float, default=None, help="override the model's probability threshold")
    ap.add_argument(
        "--detect-threshold",
        type=float,
        default=None,
        help="override the first pass's detection threshold (see Segmenter)",
    )
    ap.add_argument(
        "--training-sample",
        type=int,
        default=None,
        metavar="N",
        help="score N *training* images (every 7th id not held out) instead of the held-out split: "
        "for choosing post-processing settings without looking at the held-out images",
    )
    ap.add_argument(
        "--no-reject",
        action="store_true",
        help="segment without the evidence test on the predicted regions (Segmenter(reject=None))",
    )
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args()
    cv2.setNumThreads(2)

    ids = args.split.read_text().split()[: args.limit]
    if args.training_sample:
        held = set(ids)
        every = sorted(p.stem for p in (args.data / "images").glob("*.jpg") if p.stem not in held)
        ids = every[::7][: args.training_sample]
    seg = Segmenter(
        args.model,
        flip=None if args.flip is None else args.flip == "on",
        detect_threshold=args.detect_threshold,
        **({"reject": None} if args.no_reject else {}),
    )
    if args.threshold is not None:
        import dataclasses

        seg.spec = dataclasses.replace(seg.spec, threshold=args.threshold)
    if args.size:
        import dataclasses

        seg.spec = dataclasses.replace(seg.spec, input_size=tuple(int(v) for v in args.size.split(",")))
    crops = args.crop or ["auto"]

    if args.phantom:
        from woundview.phantom import PRESETS, render_phantom

        names = list(PRESETS) if args.phantom == "all" else args.phantom.split(",")
        samples = []
        tones = args.skin.split(",")
        for name in names:
            for tone in tones:
                pc = render_phantom(name, frames=args.frames, seed=0, skin=tone)
                tag = name if len(tones) == 1 else f"{name}-{tone}"
                samples += [
                    (f"{tag}/{f.name}", lambda f=f: f.color, lambda m=pc.gt.masks[k]: m)
                    for k, f in enumerate(pc.capture.frames)
                ]
    else:
        samples = [
            (
                i,
                lambda i=i: read_rgb_image(args.data / "images" / f"{i}.jpg"),
                lambda i=i: cv2.imread(str(args.data / "labels" / f"{i}.png"), cv2.IMREAD_GRAYSCALE) > 127,
            )
            for i in ids
        ]
    res: dict[str, dict] = {}
    per_image: dict[str, dict] = {}
    for crop in crops:
        d, j, t, passes, ratio = [], [], [], [], []
        for i, load_rgb, load_gt in samples:
            rgb, gt = load_rgb(), np.asarray(load_gt(), bool)
            t0 = time.perf_counter()
            r = seg.segment(rgb, crop=crop, name=i)
            t.append(time.perf_counter() - t0)
            passes.append(r.passes)
            a, b = dice_iou(r.mask, gt)
            d.append(a)
            j.append(b)
            per_image.setdefault(i, {})[crop] = round(a, 4)
            if gt.any():
                ratio.append(r.mask.sum() / gt.sum())
                per_image[i][f"{crop}_area_ratio"] = round(float(ratio[-1]), 4)
        res[crop] = {
            "images": len(samples),
            "dice_mean": float(np.mean(d)),
            "iou_mean": float(np.mean(j)),
            "dice_median": float(np.median(d)),
            "dice_below_0.5": int(np.sum(np.array(d) < 0.5)),
            "two_pass_fraction": float(np.mean(np.array(passes) > 1)),
            "segment_s_mean": float(np.mean(t)),
            "area_ratio_median": float(np.median(ratio)) if ratio else None,
            "area_ratio_min": float(np.min(ratio)) if ratio else None,
            "area_ratio_max": float(np.max(ratio)) if ratio else None,
        }
    h, w = seg.spec.input_size
    x = np.random.default_rng(0).integers(0, 256, (h, w, 3), dtype=np.uint8)
    seg._run(x)
    t0 = time.perf_counter()
    for _ in range(10):
        seg._run(x)
    run_s = (time.perf_counter() - t0) / 10
    out = {
        "model": str(seg.path),
        "name": seg.spec.name,
        "version": seg.spec.version,
        "flip": seg.flip,
        "threshold": seg.spec.threshold,
        "detect_threshold": seg.detect_threshold,
        "images": "training sample" if args.training_sample else "held-out",
        "input_size": [h, w],
        "model_run_s": run_s,
        "results": res,
    }
    out["per_image_dice"] = per_image
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(
        f"model {seg.spec.name} {seg.spec.version} ({seg.path}), input {w}x{h}{', flip' if seg.flip else ''}, "
        f"threshold {seg.spec.threshold:g}, detect {seg.detect_threshold}: "
        f"{1000 * run_s:.0f} ms per model run"
    )
    for crop, r in res.items():
        what = "phantom frames" if args.phantom else ("training images" if args.training_sample else "held-out images")
        print(
            f"crop={crop:5s} {r['images']} {what}: Dice {r['dice_mean']:.4f} (median "
            f"{r['dice_median']:.4f}, {r['dice_below_0.5']} below 0.5)  IoU {r['iou_mean']:.4f}  "
            f"two-pass {100 * r['two_pass_fraction']:.0f} %  {1000 * r['segment_s_mean']:.0f} ms per image  "
            f"mask/true area median {r['area_ratio_median']:.3f} ({r['area_ratio_min']:.3f}–{r['area_ratio_max']:.3f})"
        )
    if args.phantom:
        for i, v in per_image.items():
            print(f"  {i}: " + "  ".join(f"{c} {x:.3f}" for c, x in v.items()))
        groups: dict[str, list] = {}
        for i, v in per_image.items():
            groups.setdefault(i.split("/")[0], []).append(v)
        print("| preset | frames | Dice mean | Dice min | mask/true area min–max |")
        print("|---|---|---|---|---|")
        c0 = crops[0]
        for g, vs in groups.items():
            dd = [v[c0] for v in vs]
            aa = [v[f"{c0}_area_ratio"] for v in vs if f"{c0}_area_ratio" in v]
            print(
                f"| {g} | {len(vs)} | {np.mean(dd):.3f} | {np.min(dd):.3f} | {min(aa):.3f}–{max(aa):.3f} |"
                if aa
                else f"| {g} | {len(vs)} | {np.mean(dd):.3f} | — | — |"
            )


if __name__ == "__main__":
    main()
