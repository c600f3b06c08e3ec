"""Keyframe selection: N evenly spaced frames, skipping blurred ones and ones without depth on the wound.

The first keyframe returned is the reference (the frame the mesh is expressed in).
A frame whose wound region has too little valid depth, or whose sharpness
(variance of the Laplacian in that region) is well below that of the other
candidates, is replaced by the nearest acceptable neighbour within half the
spacing; for marker registration also a frame that does not share two markers
with the reference.  Frame ids named by the caller are used as given (the first
is the reference).

With ``reference="best"`` the reference is the keyframe that sees the wound best
(:func:`view_score`: the most frontal view of a wound region that is inside the
image with valid depth), not the sweep's first frame: a sweep may start at an
extreme of its ±30° range, 60° from its other end, and the reference is what
every keyframe is registered to and what the mesh is expressed in.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError, ReconstructionError
from .io import grey
from .types import Capture, RGBDFrame

log = logging.getLogger(__name__)

__all__ = ["KeyframeSelection", "select_keyframes", "wound_region", "sharpness", "view_score"]


@dataclass
class KeyframeSelection:
    positions: list[int]  # positions in capture.frames, the reference first
    substitutions: list[str] = field(default_factory=list)  # "frame 13 → 14: blurred (...)"


def wound_region(frame: RGBDFrame, masks: dict[int, np.ndarray] | None, centre_fraction: float = 0.5) -> np.ndarray:
    """The frame's wound mask when given, else a centred ellipse covering ``centre_fraction`` of width and height."""
    if masks and frame.index in masks and masks[frame.index].any():
        return masks[frame.index]
    H, W = frame.shape
    v, u = np.ogrid[:H, :W]
    return ((u - (W - 1) / 2) / (centre_fraction * W / 2)) ** 2 + (
        (v - (H - 1) / 2) / (centre_fraction * H / 2)
    ) ** 2 <= 1


def laplacian_variance(rgb: np.ndarray, region: np.ndarray | None = None) -> float:
    """Variance of the Laplacian of the grey image, inside ``region`` if given (low = blurred or out of focus)."""
    import cv2

    lap = cv2.Laplacian(grey(rgb), cv2.CV_32F)
    vals = lap if region is None else lap[region]
    return float(vals.var()) if vals.size else 0.0


def sharpness(frame: RGBDFrame, region: np.ndarray) -> float:
    """:func:`laplacian_variance` of a frame inside ``region`` (higher = sharper)."""
    return laplacian_variance(frame.color, region)


def view_score(frame: RGBDFrame, intr, masks: dict[int, np.ndarray] | None) -> tuple[float, str]:
    """How well ``frame`` sees the wound (higher is better, 0 = not at all) and why, in words.

    The score is cos(θ) × the valid-depth fraction of the wound region, θ the angle between the ray to the
    region's centroid and the normal of a plane fitted to its points (the skin's normal there, to within the
    bed's tilt); halved when a given mask touches the image border (the wound is cut).  Without a mask the
    region is a centred ellipse of 20 % of the image (about 9 cm at 45 cm), where a sweep aims.
    """
    given = bool(masks) and frame.index in masks and bool(np.asarray(masks[frame.index]).any())
    if bool(masks) and not given:
        return 0.0, "no wound in its mask"
    region = wound_region(frame, masks, centre_fraction=0.2)
    step = 4
    sub = np.zeros_like(region)
    sub[::step, ::step] = True
    v, u = np.nonzero(region & sub & (frame.depth_m > 0))
    n_region = int(np.count_nonzero(region & sub))
    if len(u) < 10 or n_region == 0:
        return 0.0, "no depth on the wound"
    P = intr.backproject(u, v, frame.depth_m[v, u].astype(float))
    c = P.mean(axis=0)
    _, _, Vt = np.linalg.svd(P - c, full_matrices=False)
    cos = abs(float(Vt[2] @ c)) / float(np.linalg.norm(c))
    score = cos * len(u) / n_region
    why = f"view {np.degrees(np.arccos(min(1.0, cos))):.0f}° off the wound's normal, {100 * len(u) / n_region:.0f} % depth"
    if given:
        m = np.asarray(masks[frame.index], bool)
        if m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any():
            score *= 0.5
            why += ", wound cut by the image border"
    return float(score), why


def _valid_fraction(frame: RGBDFrame, region: np.ndarray) -> float:
    n = int(region.sum())
    return float(np.count_nonzero(frame.depth_m[region] > 0)) / n if n else 0.0


def select_keyframes(
    capture: Capture,
    n: int = 4,
    *,
    frame_ids: Sequence[int] | None = None,
    masks: dict[int, np.ndarray] | None = None,
    min_valid_depth: float = 0.5,
    min_relative_sharpness: float = 0.5,
    markers_seen: Callable[[int], set[int]] | None = None,
    min_shared_markers: int = 2,
    reference: str = "first",
) -> KeyframeSelection:
    """Choose the keyframes' positions in ``capture.frames`` (the reference first).

    ``frame_ids`` (frame indices, the first = reference) overrides the even
    spacing.  Otherwise ``n`` frames are spaced evenly from the first to the
    last; a candidate with less than ``min_valid_depth`` valid depth in its
    wound region, or sharper than less than ``min_relative_sharpness`` × the
    candidates' median, is swapped for its nearest good neighbour.

    ``markers_seen`` (frame position → ids of the markers usable in it; for
    marker registration) adds a condition: the reference must see at least
    ``min_shared_markers`` markers and every other keyframe must share that
    many with the reference, else it is swapped the same way.

    ``reference``: ``"first"`` keeps the first keyframe of the sweep as the reference; ``"best"`` moves the
    keyframe with the highest :func:`view_score` to the front (the earliest within 2 % of the highest).  ``frame_ids`` always
    keep their order (the first named is the reference).
    """
    if reference not in ("first", "best"):
        raise InputError(f"reference {reference!r}: expected 'first' or 'best'")
    if frame_ids is not None:
        ids = [int(i) for i in frame_ids]
        if not ids:
            raise InputError("frame ids: expected at least one frame id")
        if len(set(ids)) != len(ids):
            raise InputError(f"frame ids {ids}: each frame may be named once")
        pos_of = {f.index: p for p, f in enumerate(capture.frames)}
        missing = [i for i in ids if i not in pos_of]
        if missing:
            raise InputError(f"frame ids {missing}: not in this capture (frames 0..{len(capture) - 1})")
        return KeyframeSelection([pos_of[i] for i in ids])

    if not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"keyframes: expected a positive number, got {n!r}")
    if len(capture) < n:
        raise InputError(
            f"the capture has {len(capture)} frame(s) but {n} keyframes were asked for; "
            f"record a longer sweep or ask for fewer keyframes"
        )
    targets = [int(round(x)) for x in np.linspace(0, len(capture) - 1, n)]
    half = max(0, (len(capture) - 1) // max(1, 2 * (n - 1))) if n > 1 else len(capture) - 1

    cache: dict[int, tuple[float, float]] = {}

    def stats(p: int) -> tuple[float, float]:
        if p not in cache:
            f = capture.frames[p]
            region = wound_region(f, masks)
            cache[p] = (_valid_fraction(f, region), sharpness(f, region))
        return cache[p]

    median_sharp = float(np.median([stats(p)[1] for p in targets]))

    seen: dict[int, set[int]] = {}

    def markers_of(p: int) -> set[int]:
        if p not in seen:
            seen[p] = set(markers_seen(p))
        return seen[p]

    def problem(p: int) -> str | None:
        valid, sharp = stats(p)
        if valid < min_valid_depth:
            return f"{100 * valid:.0f} % valid depth in the wound region (< {100 * min_valid_depth:.0f} %)"
        if median_sharp > 0 and sharp < min_relative_sharpness * median_sharp:
            return f"blurred (sharpness {sharp:.0f} vs median {median_sharp:.0f})"
        if markers_seen is not None:
            mine = markers_of(p)
            if not chosen:  # the reference
                if len(mine) < min_shared_markers:
                    return f"sees marker(s) {sorted(mine)} (need {min_shared_markers})"
            else:
                shared = mine & markers_of(chosen[0])
                if len(shared) < min_shared_markers:
                    return f"shares marker(s) {sorted(shared)} with the reference (need {min_shared_markers})"
        return None

    chosen: list[int] = []
    subs: list[str] = []
    for t in targets:
        why = problem(t)
        if why is None:
            chosen.append(t)
            continue
        pick = None
        for d in range(1, half + 1):
            for p in (t + d, t - d):
                if 0 <= p < len(capture) and p not in chosen and p not in targets and problem(p) is None:
                    pick = p
                    break
            if pick is not None:
                break
        if pick is None:
            log.warning(
                "keyframe candidate %d: %s, and no better neighbour within %d frames; kept",
                capture.frames[t].index,
                why,
                half,
            )
            chosen.append(t)
            continue
        msg = f"frame {capture.frames[t].index} -> {capture.frames[pick].index}: {why}"
        log.info("keyframe %s", msg)
        subs.append(msg)
        chosen.append(pick)
    if stats(chosen[0])[0] == 0.0 and all(stats(p)[0] == 0.0 for p in chosen):
        raise ReconstructionError(
            "no valid depth in the wound region of any keyframe "
            f"(frames {[capture.frames[p].index for p in chosen]}): nothing to reconstruct"
        )
    if reference == "best" and len(chosen) > 1:
        scores = [view_score(capture.frames[p], capture.intrinsics, masks)[0] for p in chosen]
        # the earliest keyframe within 2 % of the best score: near-frontal views differ by less than the noise
        # of the score (cos 11° = 0.98), and the sweep's first frame stays the reference when it is one of them
        best = next(i for i, sc in enumerate(scores) if sc >= 0.98 * max(scores))
        if best:
            log.info(
                "reference: frame %d (view score %.3f) rather than frame %d (%.3f)",
                capture.frames[chosen[best]].index,
                scores[best],
                capture.frames[chosen[0]].index,
                scores[0],
            )
            chosen = [chosen[best]] + chosen[:best] + chosen[best + 1 :]
    return KeyframeSelection(chosen, subs)
