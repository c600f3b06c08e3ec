"""The meshers' options: one frozen dataclass per method."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class BSplineOptions:
    """knot_spacing_m: control-point spacing of the cubic B-spline (finer follows sharper edges, fits more noise).
    smoothness: weight of the second-difference penalty, relative to the data term per control point.
    robust_iterations: rounds of Tukey reweighting after the first plain fit.
    tukey_c: Tukey's constant on the MAD scale (4.685: 95 % efficiency on Gaussian noise).
    footprint_cell_m: the data footprint is the set of cells of this size holding inlier points
        (closed by one cell, holes filled, largest component kept).
    mesh_spacing_m: spacing of the output grid of vertices.

    edge_scale_m: spatially adaptive smoothness (None: a uniform weight).  After each fit the penalty at a
        control point is scaled by 1 / (1 + (κ / edge_scale_m)²), κ = the magnitude of the control grid's
        second differences there (metres; a curvature × knot spacing²), Gaussian-blurred over
        ``edge_blur_cells`` cells so that only a coherent crease (the wound's rim, a steep wall's foot),
        not a noise spike, relaxes it.  The bowl of a shallow bed is κ ≈ 0.1–0.2 mm at 2 mm knots, a rim
        crease ≈ 1 mm: with 0.2 mm the bed keeps most of the smoothing while the rim is fitted nearly free.

    Defaults tuned on the phantom presets (40 frames, 4 keyframes, D435-like noise σ ≈ 0.9 mm at 46 cm).
    With one uniform weight accuracy and the rim trade off along one axis: on pis4 (2 mm, 0.1) gives AD
    0.217 mm but a wound-bed surface area −2.1 % (rim rounded by up to 0.26 mm 1 mm inside, overshoot
    +0.1 mm 2 mm outside); less smoothing (1 mm knots, 0.1) −> area +0.7 % but AD 0.256 (noise).  The adaptive
    weight (2 mm, 0.5, edge 0.2 mm) takes both: AD 0.213–0.223 mm on all five presets (sd 0.257 → 0.223)
    and bed area pis4 −2.1 → −1.1 %, sd −16.3 → −7.4 % (a height field still cannot follow its 15 mm
    walls), pis3 −0.9 → −0.5 %, heel and flat unchanged (−0.4, +0.9 %: noise roughness).
    max_control_per_axis, max_grid_per_axis: on a large region the spacings grow so that neither the
        control grid nor the output grid exceeds these counts per axis (bounded memory and time).

    rim_knot_spacing_m: the rim level (None: off).  A height field on 2 mm knots cannot turn as sharply as
        a wall that meets the skin steeply or vertically: it rounds the wall off and the bed's area reads
        low (a 6 mm deep vertical-rim bed on a leg: −9.4 % from the surface alone).  The rim level is a
        second cubic B-spline on these finer knots, fitted to the base fit's residual, whose unknowns are
        only the control points where the base fit's crease measure exceeds ``rim_crease_m`` (from the
        lower value, where noise and skin curvature stay, to full at the upper one) and two around them;
        elsewhere it is zero.  Its second-difference penalty is ``rim_smoothness`` (relative per control
        point, as ``smoothness``), divided by 1 + ``rim_relax`` × rim² on the rim.  ``rim_robust_iterations``
        Tukey rounds, from fresh weights (the rounded wall rejected some of the wall's own points).
        ``max_rim_control_per_axis`` bounds its grid as ``max_control_per_axis`` does the base one's.
        ``rim_convex_dilation``: the rim is only where the base fit's blurred Laplacian is convex (the
        wall's top) dilated by this many base cells (None: every crease, the wall's foot too).
    wall_edge_factor: grid edges longer than this × the mesh spacing are split and their cells
        re-triangulated as conforming fans (None: off) so that a steep wall has vertices down its height.
        Tuned on leg4, flat5, pis4, flat (scripts/surface_budget.py; docs/reconstruction.md): surface-only
        area error leg4 −9.4 → −1.8 %, flat5 −8.8 → −1.4 %, pis4 −1.4 → +1.3 %, flat +0.9 → +0.1 %, with
        the base smoothness raised 0.5 → 2 (the rim no longer needs a weak one): AD lower on every preset.
    """

    knot_spacing_m: float = 0.002
    smoothness: float = 2.0
    robust_iterations: int = 4
    tukey_c: float = 4.685
    footprint_cell_m: float = 0.001
    mesh_spacing_m: float = 0.0005
    max_control_per_axis: int = 100
    max_grid_per_axis: int = 500
    edge_scale_m: float | None = 0.0002
    edge_blur_cells: float = 1.0
    rim_knot_spacing_m: float | None = 0.0007
    rim_smoothness: float = 300.0
    rim_relax: float = 1e4
    rim_crease_m: tuple[float, float] = (0.0003, 0.0006)
    rim_robust_iterations: int = 2
    max_rim_control_per_axis: int = 400
    wall_edge_factor: float | None = 2.0
    rim_convex_dilation: int | None = 3


@dataclass(frozen=True)
class PoissonOptions:
    """depth: octree depth; trim: drop the invented surface (low density or far from the data);
    density_quantile: with trim, vertices below this density quantile go;
    max_distance_factor: with trim, vertices further than this × point spacing from a data point go."""

    depth: int = 8
    trim: bool = True
    density_quantile: float = 0.02
    max_distance_factor: float = 2.0


@dataclass(frozen=True)
class BallPivotingOptions:
    """radius_factors: ball radii as multiples of the mean nearest-neighbour spacing."""

    radius_factors: tuple[float, ...] = (1.0, 2.0, 4.0)


@dataclass(frozen=True)
class AlphaShapeOptions:
    """alpha_factor: alpha as a multiple of the mean nearest-neighbour spacing."""

    alpha_factor: float = 4.0
