"""Meshing of a fused cloud: one interface, four methods.

:func:`mesh_points` takes points (N, 3) in metres in the reference camera
frame with RGB colours and returns a :class:`MeshResult` whose mesh is in the
same frame, with per-vertex colour, faces oriented towards the camera.

* ``bspline`` (default) — a tensor-product cubic B-spline height field over the
  points' PCA plane, fitted by sparse penalised least squares (a
  second-difference smoothness penalty, relaxed where the surface creases) with
  Tukey reweighting on a MAD scale, evaluated on a grid and trimmed to the data's
  footprint.  PCL's ``on_nurbs``
  (Mörwald et al., the paper's method) is not reachable from Python here;
  this is the route ``shared/docs/libraries.md`` verified (100k points, 0.8 s,
  residual = noise).
* ``poisson`` — Open3D screened Poisson, trimmed by vertex density and by the
  distance to the data (untrimmed it closes the open surface into a balloon).
* ``ball-pivoting`` — Open3D BPA with radii that follow the point spacing.
* ``alpha-shape`` — Open3D alpha shape with alpha a multiple of the spacing.
* ``digs`` — a neural implicit surface (DiGS), in :mod:`woundview.neural_surface`; needs the optional
  ``neural`` extra (torch), so it is in :data:`ALL_MESHERS`, not :data:`MESHERS`.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..methods import ALL_MESHERS, MESHERS, NEURAL_MESHERS
from ..neural_surface import DiGSOptions  # torch-free: torch is imported only when a DiGS fit runs
from .bspline import BSplineSurface, fit_bspline_height_field, mesh_bspline, one_blas_thread
from .common import MeshResult, check_points
from .open3d_meshers import mesh_alpha_shape, mesh_ball_pivoting, mesh_poisson
from .options import AlphaShapeOptions, BallPivotingOptions, BSplineOptions, PoissonOptions

__all__ = [
    "MESHERS",
    "NEURAL_MESHERS",
    "ALL_MESHERS",
    "DiGSOptions",
    "BSplineOptions",
    "PoissonOptions",
    "BallPivotingOptions",
    "AlphaShapeOptions",
    "MeshResult",
    "mesh_points",
    "fit_bspline_height_field",
    "BSplineSurface",
    "one_blas_thread",
]


def mesh_points(
    points_m: np.ndarray,
    colors: np.ndarray | None = None,
    method: str = "bspline",
    *,
    options=None,
    camera_m: np.ndarray | None = None,
    progress=None,
) -> MeshResult:
    """Mesh points (N, 3) in metres; ``method`` ∈ :data:`ALL_MESHERS`; ``options`` the method's options dataclass.

    ``camera_m`` is the viewpoint the faces are oriented towards (default: the
    origin, the reference camera).  ``progress(message, fraction)`` hears from the slow ``digs`` fit.
    """
    P, C = check_points(points_m, colors)
    cam = np.zeros(3) if camera_m is None else np.asarray(camera_m, float)
    defaults = {
        "bspline": BSplineOptions,
        "poisson": PoissonOptions,
        "ball-pivoting": BallPivotingOptions,
        "alpha-shape": AlphaShapeOptions,
        "digs": DiGSOptions,
    }
    if method not in defaults:
        raise InputError(f"mesher {method!r}: expected one of {', '.join(ALL_MESHERS)}")
    opts = options if options is not None else defaults[method]()
    if not isinstance(opts, defaults[method]):
        raise InputError(f"mesher {method!r}: options must be {defaults[method].__name__}, got {type(opts).__name__}")
    if method == "digs":
        from ..neural_surface import mesh_digs

        return mesh_digs(P, C, cam, opts, progress)
    if method == "bspline":  # numpy and scipy only: nothing in it depends on buffer alignment
        return mesh_bspline(P, C, cam, opts)
    from ..determinism import run_pinned

    fn = {"poisson": mesh_poisson, "ball-pivoting": mesh_ball_pivoting, "alpha-shape": mesh_alpha_shape}[method]
    return run_pinned(fn, P, C, cam, opts)  # Open3D's meshers, as under the process-wide pin (determinism.py)
