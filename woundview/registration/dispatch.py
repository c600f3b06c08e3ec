"""The one entry point of registration: :func:`register` dispatches on the method's name."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import InputError
from ..methods import REGISTRATION_METHODS
from ..progress import ProgressFn
from ..types import Capture
from .marker_poses import register_markers
from .odometry import register_odometry
from .options import MarkerOptions, OdometryOptions
from .results import RegistrationResult


def register(
    capture: Capture,
    keyframes: Sequence[int],
    method: str,
    *,
    odometry: OdometryOptions | None = None,
    markers: MarkerOptions | None = None,
    masks: dict[int, np.ndarray] | None = None,
    progress: ProgressFn | None = None,
) -> RegistrationResult:
    """Dispatch on ``method`` ∈ :data:`REGISTRATION_METHODS`."""
    from ..determinism import run_pinned

    if method == "odometry":
        return register_odometry(capture, keyframes, options=odometry, masks=masks, progress=progress)
    if method == "markers":  # as under the process-wide pin (determinism.run_pinned)
        return run_pinned(register_markers, capture, keyframes, options=markers, progress=progress)
    raise InputError(f"registration method {method!r}: expected one of {', '.join(REGISTRATION_METHODS)}")
