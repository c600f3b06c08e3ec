#!/usr/bin/env python
"""False positives of ``segment`` on images with no wound (the issue's bad-input target).

    python scripts/eval_false_positives.py --family CACHE [--model M.onnx] [--json out.json]

The images (every one wound-free):
* ``fuseg-skin``: crops of FUSeg photographs at least 24 px away from the wound (dilated mask), from
  the *training* images left out of training (every 7th training id; never the held-out split),
  one per photograph where such a crop of at least 160×160 fits;
* ``phantom-skin``: crops of rendered phantom frames (family report seeds' cache) away from the
  wound, 256×192;
* ``noise``: uniform, Gaussian and coarse-grained colour noise, 640×480;
* ``flat``: flat colours (grey, skin tones, red, blue, black, white) with sensor noise;
* ``wall``: a white / off-white wall with a lighting gradient, sensor noise and JPEG.

A false positive is a mask covering more than 1 % of the frame (``--limit``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from woundview.segmentation import Segmenter, read_rgb_image  # noqa: E402


def synthetic(rng: np.random.Generator) -> list[tuple[str, str, np.ndarray]]:
    import cv2

    H, W = 480, 640
    out = []
    for k in range(4):
        out.append(("noise", f"uniform-{k}", rng.integers(0, 256, (H, W, 3), dtype=np.uint8)))
    for k in range(3):
        x = rng.normal(128, 40 + 20 * k, (H, W, 3))
        out.append(("noise", f"gauss-{k}", np.clip(x, 0, 255).astype(np.uint8)))
    for g in (4, 16, 64):
        small = rng.integers(0, 256, (H // g, W // g, 3)).astype(np.uint8)
        out.append(("noise", f"grain-{g}", cv2.resize(small, (W, H), interpolation=cv2.INTER_CUBIC)))
    colours = {
        "grey": (128, 128, 130),
        "skin-light": (224, 186, 160),
        "skin-medium": (190, 140, 105),
        "skin-dark": (110, 75, 55),
        "red": (180, 40, 40),
        "dark-red": (120, 30, 35),
        "blue": (40, 60, 170),
        "black": (8, 8, 10),
        "white": (245, 245, 240),
        "green": (60, 150, 70),
    }
    for name, c in colours.items():
        x = np.broadcast_to(np.array(c, np.float32), (H, W, 3)) + rng.normal(0, 3, (H, W, 3))
        out.append(("flat", name, np.clip(x, 0, 255).astype(np.uint8)))
    for k in range(4):
        base = np.array([240, 238, 230], np.float32) - rng.uniform(0, 30, 3)
        yy, xx = np.mgrid[:H, :W].astype(np.float32)
        ramp = 1.0 - 0.35 * ((xx / W) * rng.uniform(-1, 1) + (yy / H) * rng.uniform(-1, 1))
        x = base * ramp[..., None] + rng.normal(0, 2.5, (H, W, 3))
        x = np.clip(x, 0, 255).astype(np.uint8)
        ok, buf = cv2.imencode(".jpg", x, [cv2.IMWRITE_JPEG_QUALITY, 80])
        out.append(("wall", f"wall-{k}", cv2.imdecode(buf, cv2.IMREAD_COLOR)))
    return out


def away_crop(
    img: np.ndarray, mask: np.ndarray, ch: int, cw: int, margin: int, rng: np.random.Generator
) -> np.ndarray | None:
    """A ch×cw crop with no (dilated) wound pixel, or None."""
    import cv2

    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin + 1, 2 * margin + 1))
    bad = cv2.dilate(mask.astype(np.uint8), k)
    # summed-area table: a crop is free where its box sum is zero
    S = cv2.integral(bad)
    H, W = mask.shape
    free = [
        (y, x)
        for y in range(0, H - ch + 1, 16)
        for x in range(0, W - cw + 1, 16)
        if S[y + ch, x + cw] - S[y, x + cw] - S[y + ch, x] + S[y, x] == 0
    ]
    if not free:
        return None
    y, x = free[int(rng.integers(len(free)))]
    return np.ascontiguousarray(img[y : y + ch, x : x + cw])


def real_crops(args, rng: np.random.Generator) -> list[tuple[str, str, np.ndarray]]:
    import cv2

    out = []
    held = set((ROOT / "scripts" / "segmenter_val_split.txt").read_text().split())
    ids = sorted(p.stem for p in (args.data / "images").glob("*.jpg") if p.stem not in held)[args.offset :: 7][
        : args.fuseg
    ]
    for i in ids:
        img = read_rgb_image(args.data / "images" / f"{i}.jpg")
        m = cv2.imread(str(args.data / "labels" / f"{i}.png"), cv2.IMREAD_GRAYSCALE) > 127
        c = away_crop(img, m, 192, 192, 24, rng)
        if c is None:
            c = away_crop(img, m, 160, 160, 24, rng)
        if c is not None and c.std() > 8:  # not the black padding of a letter-boxed photograph
            out.append(("fuseg-skin", f"fuseg-{i}", c))
    for s in args.phantom_seeds:
        d = Path(args.family) / f"family-{s}-f40"
        for f in sorted((d / "color").glob("*.png"))[::13]:
            img = read_rgb_image(f)
            m = cv2.imread(str(d / "gt" / "masks" / f.name), cv2.IMREAD_GRAYSCALE) > 127
            c = away_crop(img, m, 192, 256, 24, rng)
            if c is not None:
                out.append(("phantom-skin", f"family-{s}/{f.stem}", c))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, default=None)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "fuseg-train")
    ap.add_argument(
        "--family",
        type=Path,
        required=True,
        help="the family cache of `woundview bench family --cache DIR` (family-SEED-fN folders)",
    )
    ap.add_argument("--phantom-seeds", type=int, nargs="*", default=[2000, 2002, 2003, 2005])
    ap.add_argument("--fuseg", type=int, default=30, help="tune-split photographs to crop from")
    ap.add_argument(
        "--offset",
        type=int,
        default=0,
        help="which training photographs: every 7th non-held-out id from this one (0: the tune split; "
        "another offset gives a disjoint set of training photographs)",
    )
    ap.add_argument("--seed", type=int, default=7, help="random seed of the synthetic images and the crops")
    ap.add_argument(
        "--no-reject",
        action="store_true",
        help="segment without the evidence test on the predicted regions (Segmenter(reject=None))",
    )
    ap.add_argument(
        "--evidence",
        default=None,
        metavar="P,DE",
        help="the evidence test's cuts instead of the model's: core probability of both passes, contrast",
    )
    ap.add_argument("--limit", type=float, default=0.01, help="mask fraction of the frame that counts as a wound")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    if args.no_reject:
        seg = Segmenter(args.model, reject=None)
    elif args.evidence:
        from woundview.segmentation import RejectRule

        bp, ct = (float(v) for v in args.evidence.split(","))
        seg = Segmenter(args.model, reject=RejectRule(bp, ct))
    else:
        seg = Segmenter(args.model)
    imgs = synthetic(rng) + real_crops(args, rng)
    rows = []
    for kind, name, rgb in imgs:
        r = seg.segment(rgb, crop="auto", name=name)
        frac = r.area_px / r.mask.size
        pmax = float(r.probability.max()) if r.probability is not None else None
        rows.append(
            {
                "kind": kind,
                "name": name,
                "mask_fraction": round(frac, 5),
                "max_probability": pmax,
                "false_positive": frac > args.limit,
            }
        )
    kinds = sorted({r["kind"] for r in rows})
    print(
        f"model {seg.spec.name} {seg.spec.version}: {len(rows)} no-wound images, false positive = mask > "
        f"{100 * args.limit:g} % of the frame"
    )
    print("| kind | images | false positives | largest mask (% of frame) |")
    print("|---|---|---|---|")
    for k in kinds + ["all"]:
        rs = [r for r in rows if k == "all" or r["kind"] == k]
        print(
            f"| {k} | {len(rs)} | {sum(r['false_positive'] for r in rs)} | "
            f"{100 * max(r['mask_fraction'] for r in rs):.2f} |"
        )
    for r in rows:
        if r["false_positive"]:
            print(f"  false positive: {r['kind']} {r['name']}: {100 * r['mask_fraction']:.1f} % of the frame")
    if args.json:
        args.json.write_text(json.dumps({"model": str(seg.path), "version": seg.spec.version, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
