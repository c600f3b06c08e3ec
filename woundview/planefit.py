"""The least-squares plane through a point set, its normal turned toward a viewpoint (the frames' one rule)."""

from __future__ import annotations

import numpy as np


def fitted_plane(points: np.ndarray, viewpoint: np.ndarray, *, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(centroid, the SVD's axes as rows: two principal in-plane directions, then the normal) of the plane
    through ``points``, the normal turned toward ``viewpoint`` (the camera sees the skin's outer side).

    ``stride``: the axes from every stride-th point (the centroid from all of them).
    """
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points[::stride] - c, full_matrices=False)
    if vt[2] @ (viewpoint - c) < 0:
        vt[2] = -vt[2]
    return c, vt
