"""The biases of the face-labelling rule and of the boundary smoothing, on analytic shapes.

A disk of radius R on a flat, non-conforming triangulated grid (spacing h, optionally jittered);
vertex labels are exact (inside the disk or not), so what is measured is what the face rule and the
smoothing do.  The figures are quoted in docs/measurements.md.
"""

from __future__ import annotations

import numpy as np
import pytest
from _measure_shapes import ellipse_perimeter, flat_ellipse, grid_mesh

from woundview.measure import measure_wound
from woundview.transfer import face_labels_from_vertices

R = 0.015


@pytest.fixture(
    scope="module", params=[(0.001, 0.0), (0.001, 0.3), (0.002, 0.3)], ids=["1mm", "1mm-jitter", "2mm-jitter"]
)
def disk_grid(request):
    h, jitter = request.param
    mesh, P, _ = grid_mesh(0.035, h, jitter=jitter, rng=np.random.default_rng(1))
    return mesh, np.hypot(P[:, 0], P[:, 1]) < R, h


def _area(mesh, vl, rule):
    fl = face_labels_from_vertices(mesh.faces, vl, rule)
    return measure_wound(mesh, fl).measurements


def test_face_rule_bounds_the_area(disk_grid):
    mesh, vl, h = disk_grid
    exact = np.pi * R * R * 1e6
    a_all = _area(mesh, vl, "all").area_mm2
    a_any = _area(mesh, vl, "any").area_mm2
    a_maj = _area(mesh, vl, "majority").area_mm2
    # "all": the faces lie inside the convex hull of inside vertices, inside the disk → never more
    assert a_all <= exact
    # "any": covers the disk except where a face straddles the edge with all three vertices outside
    # (no theorem, but a mesh finer than the curvature leaves only slivers): more on these grids
    assert a_any >= exact
    assert a_all <= a_maj <= a_any
    # majority: the edge runs through the straddling faces: |bias| within a third of an edge × perimeter
    assert abs(a_maj - exact) <= (h * 1e3) * (2 * np.pi * R * 1e3) / 3


def test_smoothing_removes_the_sawtooth(disk_grid):
    mesh, vl, h = disk_grid
    m = _area(mesh, vl, "majority")
    exact = 2e3 * np.pi * R
    raw = m.extra["raw_boundary_length_mm"]
    assert raw > 1.4 * exact  # the saw-tooth of alternating triangles: the raw loop reads ≥ 40 % long
    assert abs(m.perimeter_mm - exact) / exact < 0.02


def test_smoothing_shrinks_a_sharp_ellipse_only_slightly():
    """On a conforming boundary (no saw-tooth) the smoothing can only cut corners: a one-sided bound."""
    a, b = 0.02, 0.006
    sh = flat_ellipse(a, b, spacing=0.001)
    m = measure_wound(sh.mesh, sh.face_labels).measurements
    exact = ellipse_perimeter(a, b) * 1e3
    assert -4e-3 < (m.perimeter_mm - exact) / exact <= 1e-4
