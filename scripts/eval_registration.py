"""Registration over wide sweeps: per member, each kept keyframe's wound-bed displacement and keyframes kept.

Usage (from the repository root, with the package importable)::

    python scripts/eval_registration.py --seeds 0-19 [--family] [--frames 40] [--out table.md]

A member is a phantom and a sweep.  With ``--family`` (when ``woundview.phantom.family`` exists) the member is
the family's draw for the seed; otherwise this script's own wide sweeps are used: the pis3/pis4/sd/heel/flat
presets on a sweep of one of four kinds (Lissajous with a random start phase, a single arc, a figure of eight,
a Lissajous starting at an extreme), all reaching about ±30° both ways, 35–55 cm away, with hand jitter.

Displacement of a kept keyframe: the ground-truth wound-bed vertices (reference camera frame) mapped by the
estimated T_reference_keyframe ∘ inverse(true T_reference_keyframe); the *maximum* over the bed, in mm.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from woundview.phantom.render import look_at
from woundview.types import apply, invert_rigid

SWEEPS = ("lissajous", "arc", "eight", "extreme")
PRESETS = ("pis4", "pis3", "sd", "heel", "flat")


def _jitter(rng, t, amp, k=3):
    out = np.zeros_like(t)
    for _ in range(k):
        f = rng.uniform(1.5, 5.0)
        out += rng.uniform(0.5, 1.0) * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    return amp * out / k


def wide_sweep(kind: str, n: int, seed: int, max_deg: float = 30.0) -> list[np.ndarray]:
    """T_world_camera of ``n`` frames of a sweep of ``kind`` over the wound at the world origin."""
    rng = np.random.default_rng([seed, 0x5EE9])
    amp = math.radians(max_deg - 1.0)
    tt = np.linspace(0.0, 1.0, 20001)
    if kind == "lissajous":  # 1 × 1.5 cycles from a random phase
        ph = rng.uniform(0, 2 * np.pi)
        hh, ww = amp * np.sin(2 * np.pi * tt + ph), amp * np.sin(3 * np.pi * tt + 1.5 * ph)
    elif kind == "arc":  # one arc corner to corner through the middle, bowed
        s = rng.choice([-1.0, 1.0])
        hh = amp * (2 * tt - 1)
        ww = s * amp * (0.9 * (2 * tt - 1) + 0.35 * np.sin(np.pi * tt) * rng.uniform(-1, 1))
        ww = np.clip(ww, -amp, amp)
    elif kind == "eight":  # a figure of eight from a random phase
        ph = rng.uniform(0, 2 * np.pi)
        hh, ww = amp * np.sin(2 * np.pi * tt + ph), amp * np.sin(4 * np.pi * tt + 2 * ph)
    elif kind == "extreme":  # starts at a corner, spirals in and out
        c = rng.choice([-1.0, 1.0], size=2)
        r = 1.0 - 0.7 * np.sin(np.pi * tt)
        a = 2 * np.pi * 1.25 * tt
        hh = amp * c[0] * r * np.cos(a)
        ww = amp * c[1] * r * np.cos(a - np.pi / 2 * (1 - r))
    else:
        raise ValueError(kind)
    if rng.uniform() < 0.5:
        hh, ww = ww, hh
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(hh), np.diff(ww)))])
    t = np.interp(np.linspace(0.0, cum[-1], n), cum, tt)
    h = np.interp(t, tt, hh)
    w = np.interp(t, tt, ww)
    shaky = rng.uniform(0.3, 1.5)
    h = h + _jitter(rng, t, math.radians(1.5) * shaky)
    w = w + _jitter(rng, t, math.radians(1.5) * shaky)
    dist = rng.uniform(0.38, 0.52) + _jitter(rng, t, 0.03)
    roll = _jitter(rng, t, math.radians(3.0) * shaky)
    aim = np.stack([_jitter(rng, t, 0.004), _jitter(rng, t, 0.004), np.zeros_like(t)], axis=1)
    trem_ang = rng.normal(0.0, math.radians(0.12) * shaky, size=(n, 3))
    trem_pos = rng.normal(0.0, 0.0003 * shaky, size=(n, 3))
    poses = []
    for i in range(n):
        hi, wi = h[i] + trem_ang[i, 0], w[i] + trem_ang[i, 1]
        view = np.array([math.tan(hi), math.tan(wi), 1.0])
        view /= np.linalg.norm(view)
        pos = aim[i] + dist[i] * view + trem_pos[i]
        poses.append(look_at(pos, aim[i], np.array([0.0, 1.0, 0.0]), roll[i] + trem_ang[i, 2]))
    return poses


def member(seed: int, frames: int, family: bool, cache: str | None = None):
    """(name, PhantomCapture) of the seed's member (rendered once into ``cache`` when given)."""
    if cache:
        import pickle

        f = Path(cache) / f"{'family' if family else 'wide'}-{seed}-{frames}.pkl"
        if f.is_file():
            return pickle.loads(f.read_bytes())
        out = member(seed, frames, family)
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_bytes(pickle.dumps(out))
        return out
    if family:
        from woundview.phantom import family as fam  # type: ignore[attr-defined]

        pc = fam.render_member(seed) if hasattr(fam, "render_member") else fam.render_random(seed)
        return f"family {seed}", pc
    from woundview.phantom.source import render_phantom

    rng = np.random.default_rng([seed, 0xFA])
    preset = PRESETS[seed % len(PRESETS)]
    kind = SWEEPS[(seed // len(PRESETS)) % len(SWEEPS)] if seed < 20 else SWEEPS[int(rng.integers(len(SWEEPS)))]
    skin = ("light", "medium", "dark")[int(rng.integers(3))]
    pc = render_phantom(preset, poses=wide_sweep(kind, frames, seed), seed=seed, skin=skin)
    return f"{preset}/{kind}/{skin}", pc


class _FolderMember:
    """A written phantom (capture folder + ``gt/``) read back: ``capture`` and ``gt`` (masks, poses, wound bed)."""

    def __init__(self, path: Path) -> None:
        from types import SimpleNamespace

        from woundview.io import read_mask
        from woundview.phantom.output import read_gt_poses
        from woundview.sources import read_capture
        from woundview.types import Mesh

        self.capture = read_capture(path)
        g = path / "gt"
        masks = {i: read_mask(f) for i, f in enumerate(sorted((g / "masks").glob("*.png")))}
        self.gt = SimpleNamespace(
            masks=masks, T_world_camera=read_gt_poses(g / "poses.txt"), wound_bed=Mesh.load_ply(g / "wound_bed.ply")
        )
        fam = g / "family.json"
        self.name = path.name
        if fam.is_file():
            p = json.loads(fam.read_text())
            p = p.get("family", p)
            self.name = (
                f"{path.name} {p.get('sweep')} {p.get('wall')} {p.get('skin')}"
                f"{' R{:.0f}'.format(p['limb_radius_mm']) if p.get('limb_radius_mm') else ''} "
                f"{p.get('long_axis_mm', 0):.0f}mm d{p.get('depth_mm', 0):.1f}"
            )


def bed_displacement_max_m(T_est, T_true, bed_ref) -> float:
    D = np.asarray(T_est, float) @ invert_rigid(np.asarray(T_true, float))
    return float(np.linalg.norm(apply(D, bed_ref) - bed_ref, axis=1).max())


def evaluate(pc, frame_ids=None, keyframes: int = 4, masks: str = "gt") -> dict:
    from woundview.keyframes import select_keyframes
    from woundview.pipeline.reconstruct import ReconstructConfig
    from woundview.registration import register

    cap, gt = pc.capture, pc.gt
    m = gt.masks if masks == "gt" else None
    cfg = ReconstructConfig(keyframes=keyframes, frame_ids=frame_ids)
    t0 = time.process_time()
    try:
        sel = select_keyframes(
            cap, keyframes, frame_ids=frame_ids, masks=m, min_valid_depth=cfg.min_valid_depth, reference=cfg.reference
        )
        reg = register(cap, sel.positions, "odometry", odometry=cfg.odometry, masks=m)
    except (AttributeError, TypeError):  # a release before the reference choice and the pose graph
        sel = select_keyframes(cap, keyframes, frame_ids=frame_ids, masks=m)
        reg = register(cap, sel.positions, "odometry", odometry=cfg.odometry)
    cpu = time.process_time() - t0
    ref = reg.keyframes[0].index
    T_ref_world = invert_rigid(gt.T_world_camera[ref])
    bed = apply(T_ref_world, gt.wound_bed.vertices_m)
    rows = []
    for k in reg.keyframes:
        T_true = T_ref_world @ gt.T_world_camera[k.index]
        ang = math.degrees(math.acos(np.clip((np.trace(T_true[:3, :3]) - 1) / 2, -1, 1)))
        d = None
        if np.all(np.isfinite(k.T_reference_keyframe)):
            d = 1000 * bed_displacement_max_m(k.T_reference_keyframe, T_true, bed)
        rows.append({"index": k.index, "kept": k.kept, "reason": k.reason, "disp_mm": d, "angle_deg": ang})
    kept = [r for r in rows if r["kept"]]
    return {
        "reference": ref,
        "keyframes": rows,
        "kept": len(kept),
        "n": len(rows),
        "worst_kept_mm": max([r["disp_mm"] for r in kept if r["index"] != ref] or [0.0]),
        "cpu_s": cpu,
        "warnings": list(reg.warnings),
        "pairs": [dict(e.to_dict(), true_error_mm=_pair_error_mm(e, gt)) for e in getattr(reg, "edges", [])],
    }


def _pair_error_mm(e, gt) -> float | None:
    """A pair's own error against the truth: max displacement of the bed (in the pair's target camera)."""
    if e.T_target_source is None or not np.all(np.isfinite(e.T_target_source)):
        return None
    T_t_world = invert_rigid(gt.T_world_camera[e.target])
    T_true = T_t_world @ gt.T_world_camera[e.source]
    return 1000 * bed_displacement_max_m(e.T_target_source, T_true, apply(T_t_world, gt.wound_bed.vertices_m))


def _row(lines: list, s, r) -> None:
    kfs = ", ".join(f"{k['index']} ({k['angle_deg']:.0f})" for k in r["keyframes"])
    drops = "; ".join(
        f"{k['index']}: {k['reason']}" + (f" [{k['disp_mm']:.1f} mm]" if k["disp_mm"] else "")
        for k in r["keyframes"]
        if not k["kept"]
    )
    line = (
        f"| {s} | {r['member']} | {r['reference']} | {kfs} | {r['kept']}/{r['n']} | {r['worst_kept_mm']:.3f} | "
        f"{drops or '—'} | {r['cpu_s']:.2f} |"
    )
    lines.append(line)
    print(line, flush=True)


def _seeds(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out += list(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-19")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--family", action="store_true")
    ap.add_argument("--keyframes", type=int, default=4)
    ap.add_argument(
        "--shifts",
        type=int,
        default=0,
        help="instead of the default keyframes, N sets named with --frame-ids semantics (the first is "
        "the reference): k + (0, 12, 24, 35) for k = 0..N-1, as a repeatability run shifts them",
    )
    ap.add_argument(
        "--captures",
        nargs="*",
        default=None,
        help="written phantom folders (capture + gt/) to evaluate instead of --seeds",
    )
    ap.add_argument("--cache", default=None, help="keep rendered members here (pickles) and reuse them")
    ap.add_argument("--out", default=None, help="also write the table (markdown) here")
    ap.add_argument("--json", default=None, help="write per-member results (JSON) here")
    a = ap.parse_args(argv)
    lines = [
        "| seed | member | reference | keyframes (angle to ref °) | kept | worst kept disp. (mm, max over bed) | "
        "dropped | reg CPU (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    print("\n".join(lines), flush=True)
    results = []
    todo = (
        [(i, Path(c)) for i, c in enumerate(a.captures)]
        if a.captures is not None
        else [(s, None) for s in _seeds(a.seeds)]
    )
    for s, path in todo:
        if path is not None:
            pc = _FolderMember(path)
            name = pc.name
        else:
            name, pc = member(s, a.frames, a.family, a.cache)
        sets = [None] if not a.shifts else [tuple(k + d for d in (0, 12, 24, 35)) for k in range(a.shifts)]
        for ids in sets:
            r = evaluate(pc, frame_ids=ids, keyframes=a.keyframes)
            r.update(seed=s, member=name if ids is None else f"{name} ids {','.join(map(str, ids))}")
            results.append(r)
            _row(lines, s, r)

    n = len(results)
    ok03 = sum(r["worst_kept_mm"] <= 0.3 for r in results)
    over1 = sum(r["worst_kept_mm"] > 1.0 for r in results)
    ok3 = sum(r["kept"] >= 3 for r in results)
    summary = (
        f"\n{n} members: worst kept ≤ 0.3 mm on {ok03}/{n} ({100 * ok03 / n:.0f} %); a kept keyframe > 1 mm "
        f"off on {over1}; ≥ 3 of 4 kept on {ok3}/{n} ({100 * ok3 / n:.0f} %); "
        f"median reg CPU {np.median([r['cpu_s'] for r in results]):.2f} s; "
        f"process max RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024} MB"
    )
    print(summary)
    if a.out:
        Path(a.out).write_text("\n".join(lines) + "\n" + summary + "\n")
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
