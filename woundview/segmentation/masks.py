"""Mask cleaning, the rule applied after every pass: holes filled, specks dropped, the largest component kept
with every component of at least a tenth of its area."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# ----------------------------------------------------------------------------- mask cleaning


@dataclass(frozen=True)
class CleanRule:
    """Which parts of a raw mask are kept (see the module docstring)."""

    fill_holes: bool = True
    min_area_fraction: float = 1e-4  # of the image; smaller components are specks
    min_area_px: int = 16
    keep_fraction: float = 0.1  # keep components of at least this fraction of the largest one


@dataclass(frozen=True)
class Component:
    """One connected wound region: area in pixels, box (x0, y0, x1, y1) exclusive end, centroid (x, y)."""

    area_px: int
    bbox: tuple[int, int, int, int]
    centroid: tuple[float, float]


def _components(mask: np.ndarray) -> tuple[np.ndarray, list[Component]]:
    import cv2

    n, labels, stats, cents = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    comps = [
        Component(
            int(stats[i, cv2.CC_STAT_AREA]),
            (int(stats[i, 0]), int(stats[i, 1]), int(stats[i, 0] + stats[i, 2]), int(stats[i, 1] + stats[i, 3])),
            (float(cents[i, 0]), float(cents[i, 1])),
        )
        for i in range(1, n)
    ]
    return labels, comps


def fill_holes(mask: np.ndarray) -> np.ndarray:
    """Set every background pixel not 4-connected to the image border (same as
    ``scipy.ndimage.binary_fill_holes``; a flood fill from the border: 2 ms instead of 45 ms at 640×480)."""
    import cv2

    h, w = mask.shape
    pad = np.zeros((h + 2, w + 2), np.uint8)
    pad[1:-1, 1:-1] = mask
    ff = np.zeros((h + 4, w + 4), np.uint8)
    cv2.floodFill(pad, ff, (0, 0), 2, flags=4)
    return pad[1:-1, 1:-1] != 2


def clean_mask(mask: np.ndarray, rule: CleanRule = CleanRule()) -> tuple[np.ndarray, list[Component]]:
    """Fill holes, drop specks, keep the largest component and those ≥ ``keep_fraction`` of it.

    Returns the cleaned bool mask and its components, largest first.
    """
    m = np.asarray(mask, dtype=bool)
    if rule.fill_holes and m.any():
        m = fill_holes(m)
    labels, comps = _components(m)
    if not comps:
        return np.zeros_like(m), []
    floor = max(rule.min_area_px, rule.min_area_fraction * m.size)
    largest = max(c.area_px for c in comps)
    keep = [i for i, c in enumerate(comps) if c.area_px >= floor and c.area_px >= rule.keep_fraction * largest]
    out = np.isin(labels, np.array(keep, dtype=labels.dtype) + 1) if keep else np.zeros_like(m)
    kept = sorted((comps[i] for i in keep), key=lambda c: -c.area_px)
    return out, kept
