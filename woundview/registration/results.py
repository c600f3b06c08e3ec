"""What registration returns: one :class:`KeyframeResult` per keyframe in a :class:`RegistrationResult`."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__package__)  # the package's one logger, "woundview.registration"


@dataclass
class KeyframeResult:
    """How one keyframe was placed in the reference camera frame.

    ``index`` is the 0-based frame index in the capture's order.
    ``fitness`` (0..1) and ``rmse_m`` are those of the final alignment step:
    for odometry the refinement against the reference (fraction of pixels with
    a correspondence, inlier RMSE), for markers the fraction of the
    reference's corners shared and the Kabsch residual RMS.  The reference
    itself has fitness 1 and RMSE 0.
    """

    index: int
    T_reference_keyframe: np.ndarray
    kept: bool = True
    reason: str | None = None
    fitness: float | None = None
    rmse_m: float | None = None
    method: str = ""
    T_reference_keyframe_tracked: np.ndarray | None = None  # odometry: before refinement
    refine_shift_m: float | None = None  # odometry: how far refinement moved the keyframe's points
    refine_rotation_deg: float | None = None
    shared_corners: int | None = None  # markers
    marker_sides_m: dict[int, float] = field(default_factory=dict)  # markers: measured side per marker id
    warnings: list[str] = field(default_factory=list)

    def drop(self, reason: str) -> None:
        self.kept = False
        self.reason = reason
        log.warning("keyframe %d dropped: %s", self.index, reason)

    def warn(self, message: str) -> None:
        self.warnings.append(message)
        log.warning("keyframe %d: %s", self.index, message)

    def to_dict(self) -> dict:
        d = {
            "index": int(self.index),
            "kept": bool(self.kept),
            "reason": self.reason,
            "method": self.method,
            "fitness": None if self.fitness is None else float(self.fitness),
            "rmse_m": None if self.rmse_m is None else float(self.rmse_m),
            "T_reference_keyframe": np.asarray(self.T_reference_keyframe, float).tolist(),
            "warnings": list(self.warnings),
        }
        if self.refine_shift_m is not None:
            d["refine_shift_m"] = float(self.refine_shift_m)
            d["refine_rotation_deg"] = float(self.refine_rotation_deg or 0.0)
        if self.shared_corners is not None:
            d["shared_corners"] = int(self.shared_corners)
        if self.marker_sides_m:
            d["marker_sides_m"] = {str(k): float(v) for k, v in self.marker_sides_m.items()}
        return d


@dataclass
class RegistrationResult:
    keyframes: list[KeyframeResult]  # reference first
    timings_s: dict[str, float] = field(default_factory=dict)
    tracked_frames: list[int] = field(default_factory=list)  # odometry: frame positions on the tracking chain
    warnings: list[str] = field(default_factory=list)
    edges: list = field(default_factory=list)  # odometry: the keyframe pairs of the pose graph (GraphEdge)

    @property
    def kept(self) -> list[KeyframeResult]:
        return [k for k in self.keyframes if k.kept]
