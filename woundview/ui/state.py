"""What the controller holds and answers, as plain data: the stages and events, a :class:`Reply`, a result as it is
drawn (:class:`ResultView`, :class:`KeyframeImage`) and each of its versions, a correction being previewed, the
preliminary numbers and the capture's settings.  Imported by the controller and its parts
(:mod:`.corrections`, :mod:`.saving`) and re-exported by :mod:`woundview.ui.controller`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from ..types import CameraIntrinsics, Measurements, Mesh

Stage = Literal["live", "waiting", "capturing", "processing", "result", "failed"]

Event = Literal[
    "stage", "progress", "hints", "cloud", "image", "result", "sessions", "notice", "preview", "preliminary"
]


@dataclass
class Reply:
    ok: bool
    message: str


@dataclass
class KeyframeImage:
    """One keyframe's image as the UI shows it (its colour, mask and pose; the measurement's own keyframe, with
    its depth for transferring labels, is :class:`woundview.transfer.KeyframeView`)."""

    index: int  # frame index in the capture
    color: np.ndarray  # RGB uint8
    depth_m: np.ndarray | None
    mask: np.ndarray | None
    T_reference_keyframe: np.ndarray


@dataclass
class ResultView:
    """What is drawn of one result, in the reference camera frame (metres)."""

    measurements: Measurements
    mesh: Mesh
    face_labels: np.ndarray | None  # bool per face: wound bed
    boundary_m: list[np.ndarray]  # closed polylines (N, 3)
    length_axis_m: np.ndarray | None  # (2, 3) end points
    width_axis_m: np.ndarray | None
    keyframes: list[KeyframeImage]
    intrinsics: CameraIntrinsics
    n_beds: int = 1
    bed: int = 0
    head_angle_rad: float = 0.0


@dataclass
class ResultVersion:
    number: int
    label: str
    result: Any
    view: ResultView
    created: str
    processing_s: float | None  # None: reopened from the records store, which keeps no processing time
    masks: dict[int, np.ndarray] | None = None
    parent: int | None = None  # the version a correction was made on
    #: its number in the records store once saved (the same as ``number`` for visits saved since schema 3; a
    #: visit saved before keeps the store's own order, the app shows the app's)
    store_version: int | None = None


@dataclass
class PendingCorrection:
    """A correction previewed, not yet a version (``AppController.pending``)."""

    label: str
    result: Any
    view: ResultView
    seconds: float
    parent: int  # the number of the version it was made on
    masks: dict[int, np.ndarray] | None  # every keyframe's mask after the edit (None: not a mask edit)
    regions: dict[int, np.ndarray]  # frame index → the pixels added or removed (to draw the preview)
    area_before_mm2: float | None
    area_after_mm2: float | None
    area_change: float | None  # (after − before) / before
    needs_confirmation: bool
    operator: str
    armed: bool = False  # the first Apply of a large change was pressed: the next one applies it


@dataclass(frozen=True)
class CaptureConfig:
    #: frames in a guided sweep before it ends by itself (a replay source ends at its own last frame)
    max_frames: int = 120


@dataclass(frozen=True)
class Preliminary:
    """A sweep's numbers before their 1σ and verdicts: ``values`` in the units of their keys (``area_mm2``,
    ``perimeter_mm``, …, None where not measured), the outline in the reference camera frame (metres), and
    when they came (seconds after the sweep's end)."""

    values: dict[str, float | None]
    boundary_m: np.ndarray
    after_sweep_s: float
