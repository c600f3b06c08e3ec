#!/usr/bin/env python
"""Dice per skin tone: the Individual Typology Angle (ITA°) of each FUSeg image's periwound skin.

    python scripts/eval_skin_tone.py --split heldout [--model M.onnx] [--json out.json]
    python scripts/eval_skin_tone.py --split tune          # training images left out of training

ITA° = atan2(L* − 50, b*) · 180/π, from the median CIELAB L* and b* (D65, sRGB) of the periwound
skin: the ring from 6 px to 6 px + half the wound's equivalent radius (at least 24 px) outside the
ground-truth mask, without near-black pixels (L* < 8: the letter-box padding, shadow) and without
saturated highlights (L* > 97).  Bands are the usual ITA categories (very light > 55°, light
41–55°, intermediate 28–41°, tan 10–28°, brown −30–10°, dark < −30°), adjacent ones merged from
the dark end until each holds at least ``--min-band`` images of the scored split.  Per band: mean
Dice with a bootstrap 95 % interval (``--boot`` resamples of the band's images, seeded).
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

from woundview.segmentation import Segmenter, read_rgb_image  # noqa: E402

CATEGORIES = [
    ("dark", -90.0, -30.0),
    ("brown", -30.0, 10.0),
    ("tan", 10.0, 28.0),
    ("intermediate", 28.0, 41.0),
    ("light", 41.0, 55.0),
    ("very light", 55.0, 90.0),
]


def ita_deg(rgb: np.ndarray, mask: np.ndarray) -> float | None:
    import cv2

    m = mask.astype(np.uint8)
    area = int(m.sum())
    rr = max(24, int(round(0.5 * math.sqrt(max(area, 1) / math.pi))))
    k = lambda r: cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))  # noqa: E731
    inner = cv2.dilate(m, k(6)) > 0
    outer = cv2.dilate(m, k(6 + rr)) > 0
    ring = outer & ~inner
    lab = cv2.cvtColor(rgb.astype(np.float32) / 255.0, cv2.COLOR_RGB2Lab)
    L, b = lab[..., 0], lab[..., 2]
    ok = ring & (L > 8) & (L < 97)
    if ok.sum() < 50:
        return None
    return float(math.degrees(math.atan2(float(np.median(L[ok])) - 50.0, float(np.median(b[ok])))))


def merge_bands(itas: list[float], min_n: int) -> list[tuple[str, float, float]]:
    bands = [list(c) for c in CATEGORIES]
    counts = lambda: [sum(lo <= x < hi for x in itas) for _, lo, hi in bands]  # noqa: E731
    while len(bands) > 1:
        c = counts()
        small = [i for i, n in enumerate(c) if n < min_n]
        if not small:
            break
        i = small[0]
        j = i + 1 if i + 1 < len(bands) else i - 1  # merge with the next lighter band (the last: the darker)
        a, b = sorted((i, j))
        bands[a : b + 1] = [[f"{bands[a][0]} – {bands[b][0]}", bands[a][1], bands[b][2]]]
    return [tuple(b) for b in bands]


def main() -> None:
    import cv2

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, default=None)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "fuseg-train")
    ap.add_argument("--split", choices=["heldout", "tune"], default="tune")
    ap.add_argument("--tune", type=int, default=60, help="--split tune: every 7th training id, the first N")
    ap.add_argument("--min-band", type=int, default=20)
    ap.add_argument("--boot", type=int, default=2000)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    held = (ROOT / "scripts" / "segmenter_val_split.txt").read_text().split()
    if args.split == "heldout":
        ids = held
    else:
        hs = set(held)
        ids = sorted(p.stem for p in (args.data / "images").glob("*.jpg") if p.stem not in hs)[::7][: args.tune]
    seg = Segmenter(args.model)
    rows = []
    for i in ids:
        rgb = read_rgb_image(args.data / "images" / f"{i}.jpg")
        gt = cv2.imread(str(args.data / "labels" / f"{i}.png"), cv2.IMREAD_GRAYSCALE) > 127
        r = seg.segment(rgb, crop="auto", name=i)
        tot = int(r.mask.sum()) + int(gt.sum())
        dice = 1.0 if tot == 0 else 2 * int((r.mask & gt).sum()) / tot
        rows.append({"id": i, "ita_deg": ita_deg(rgb, gt) if gt.any() else None, "dice": dice})
    scored = [r for r in rows if r["ita_deg"] is not None]
    bands = merge_bands([r["ita_deg"] for r in scored], args.min_band)
    rng = np.random.default_rng(0)
    mean_all = float(np.mean([r["dice"] for r in rows]))
    print(
        f"model {seg.spec.name} {seg.spec.version}, {args.split} split: {len(rows)} images ({len(scored)} with a "
        f"periwound ITA), mean Dice {mean_all:.4f}"
    )
    print("| ITA band | ITA° range | images | mean Dice | bootstrap 95 % interval | wholly below the mean? |")
    print("|---|---|---|---|---|---|")
    out_bands = []
    for name, lo, hi in bands:
        d = np.array([r["dice"] for r in scored if lo <= r["ita_deg"] < hi])
        if not len(d):
            continue
        bs = rng.choice(d, (args.boot, len(d)), replace=True).mean(axis=1)
        ci = (float(np.percentile(bs, 2.5)), float(np.percentile(bs, 97.5)))
        below = ci[1] < mean_all
        out_bands.append(
            {
                "band": name,
                "ita_range": [lo, hi],
                "images": len(d),
                "dice_mean": float(d.mean()),
                "ci95": ci,
                "wholly_below_mean": below,
            }
        )
        print(
            f"| {name} | {lo:g} … {hi:g} | {len(d)} | {d.mean():.4f} | {ci[0]:.4f} – {ci[1]:.4f} | "
            f"{'yes' if below else 'no'} |"
        )
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "model": str(seg.path),
                    "version": seg.spec.version,
                    "split": args.split,
                    "mean_dice": mean_all,
                    "bands": out_bands,
                    "rows": rows,
                },
                indent=1,
            )
        )


if __name__ == "__main__":
    main()
