"""A synthetic wound phantom with exact ground truth.

A skin surface (flat, or a limb-like / heel-like cylinder) with procedural
texture, one or more wound beds (irregular outline, depth profile, granulation
with slough, pink rim, a wet specular bed), optionally two ArUco markers, and
a background sheet — rendered along a hand-held arc with D435-like depth and
colour noise.  Beside the frames comes exact ground truth (masks, poses, the
rendered surface, the bed and its measurements), computed from the analytic
description, never from the frames.

* :data:`PRESETS` — name → :class:`~woundview.phantom.shapes.PhantomSpec`
  (``pis3``, ``pis4``, ``sd``, ``heel``, ``flat``, ``bowl``);
* :func:`render_phantom` → :class:`PhantomCapture` (a ``Capture`` and a :class:`PhantomGroundTruth`);
* :func:`write_phantom` writes a capture folder (or ``capture.db3``) plus ``gt/``;
* :func:`read_ground_truth` reads ``gt/`` back;
* :class:`PhantomSource` — the frame source behind ``open_phantom("phantom:PRESET")``.

World frame: origin at the main wound's centre on the intact skin, ``+Z`` the
outward skin normal there, ``+Y`` toward the patient's head; metres.
"""

from __future__ import annotations

from .groundtruth import PhantomGroundTruth
from .output import read_ground_truth, write_phantom
from .shapes import PRESETS, PhantomSpec, Skin, WoundBed, get_preset
from .source import PhantomCapture, PhantomSource, is_phantom_spec, open_phantom, render_phantom

__all__ = [
    "PRESETS",
    "PhantomSpec",
    "Skin",
    "WoundBed",
    "get_preset",
    "PhantomGroundTruth",
    "PhantomCapture",
    "PhantomSource",
    "render_phantom",
    "is_phantom_spec",
    "open_phantom",
    "write_phantom",
    "read_ground_truth",
]
