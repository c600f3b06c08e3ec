"""What the app says to a nurse, as plain functions on strings (no viser): quality reasons in plain words, the
viewer's version of the status line.

The pipeline's reasons are written for engineers (figures, thresholds, keyframe numbers) and stay exactly as
they are in ``measurements.json`` and every export; the result panel shows :func:`plain_reason` of each and
keeps the engineer's text behind its "Details" toggle.
"""

from __future__ import annotations

import re

from ..protocol import WORKING_DISTANCE_M, working_distance_text  # noqa: F401 — said by the app's texts

_NUMBER_NAMES = {
    "area_mm2": "The area",
    "perimeter_mm": "The perimeter",
    "length_mm": "The length",
    "width_mm": "The width",
    "max_depth_mm": "The maximum depth",
    "mean_depth_mm": "The mean depth",
    "volume_mm3": "The volume",
    "box_length_mm": "The box length",
    "box_width_mm": "The box width",
    "box_depth_mm": "The box depth",
}

#: (the start of a pipeline reason, what a nurse reads instead); the first match wins, so longer starts first
PLAIN_REASONS: tuple[tuple[str, str], ...] = (
    (
        "the segmentation model is unsure of the wound's edge",
        "The wound's edge is unclear in the pictures: check the outline and correct it if it is wrong.",
    ),
    (
        "no measurable depth",
        "The wound is too shallow for its depth to be measured: depth and volume are not reliable.",
    ),
    (
        "the wound bed is only",
        "The wound is too narrow for its walls to be measured: area, depth and volume are not reliable.",
    ),
    (
        "area_mm2: the bed's depth is below the detection limit",
        "The wound is too narrow or shallow for its depth to be seen, and depth adds surface: the area may read low.",
    ),
    ("the skin curves by", "The wound wraps round a curved limb: its length or width along the skin is uncertain."),
    (
        "several wound beds of similar size",
        "More than one wound area of similar size was found: check that the right one is measured.",
    ),
    ("steep wound walls", "The wound has steep walls: area, depth and volume may read a little low."),
    (
        "the wound reaches the edge of the reconstructed surface",
        "The wound runs off the edge of the scanned skin: sweep again with more skin around it.",
    ),
    ("the wound bed has", "There is skin inside the outline: check the outline."),
    (
        "the head direction is nearly perpendicular",
        "The head-to-toe direction lies across the skin: length and width follow the wound's long axis instead.",
    ),
    (
        "little skin visible around the wound",
        "Too little skin was seen around the wound: depth and volume are uncertain. Sweep again with skin in view.",
    ),
    ("the skin around the wound is irregular", "The skin around the wound is uneven: depth and volume are uncertain."),
    ("surface-fit residual high", "The scanned surface is noisy: sweep again, more slowly."),
    (
        "wound cut by the image border",
        "The wound was partly outside the picture: keep all of it in view while sweeping.",
    ),
    ("masks disagree between keyframes", "The outline differs between pictures: check the outline."),
    (
        "little depth coverage on the wound bed",
        "The camera got few depth readings on the wound: avoid glare and sweep again.",
    ),
    ("leaving out one keyframe loses the wound bed", "The wound was found in too few pictures: sweep again."),
    ("keyframe(s) dropped by registration", "Some pictures could not be lined up and were left out."),
    ("undermined wall", "Part of the wound lies under overhanging skin: it is not measured there."),
)


def plain_reason(reason: str) -> str:
    """A quality reason in words a nurse reads at a glance, without the engineering figures.

    An unknown reason (a newer rule, a rejection's own words) is shown by its rule: the text before its
    figures, first letter capitalised, so nothing is ever hidden.
    """
    low = reason.strip()
    for start, words in PLAIN_REASONS:
        if low.lower().startswith(start.lower()):
            return words
    m = re.match(r"(\w+_mm\d?): the surface model's 2σ", low)
    if m:
        name = _NUMBER_NAMES.get(m.group(1), m.group(1))
        return f"{name} may be off by more than its tolerance (steep walls, head direction)."
    m = re.match(r"(\w+_mm\d?): the segmentation mask's edge could move it", low)
    if m:
        name = _NUMBER_NAMES.get(m.group(1), m.group(1))
        return (
            f"{name} depends on where the wound's edge lies, and the pictures do not place the edge closely "
            f"enough for its tolerance."
        )
    m = re.match(r"(\w+_mm\d?): its 2σ", low)
    if m:
        name = _NUMBER_NAMES.get(m.group(1), m.group(1))
        return f"{name} may be off by more than its tolerance (its uncertainty is larger than the tolerance)."
    head = re.split(r":|;| \(", low, maxsplit=1)[0].strip() or low
    return head[:1].upper() + head[1:] + ("" if head.endswith(".") else ".")


#: phrases of the operator's status line that a viewer cannot act on, and what the viewer reads instead
_OPERATOR_ONLY = (
    (
        re.compile(r"Point the camera at the wound, then press Capture\.?"),
        "Live view: the operator is aiming the camera at the wound.",
    ),
    (re.compile(r"\s*Check the outline; tap to correct it if needed\.?"), " The operator checks the outline."),
    (
        re.compile(r"Hold the camera still at the start of the sweep\.?"),
        "The operator holds the camera still at the start of the sweep.",
    ),
    (
        re.compile(r"Sweep in an arc around the wound, keeping it in view\.?"),
        "The operator sweeps the camera in an arc around the wound.",
    ),
    (re.compile(r"press Capture and sweep again\.?"), "the operator sweeps again."),
    (re.compile(r"[;,]?\s*tap to correct it( if needed)?", re.I), ""),
)


def viewer_message(message: str) -> str:
    """The status line's message as a viewer (read only) sees it: nothing that asks for a tap or a press."""
    out = message
    for pat, repl in _OPERATOR_ONLY:
        out = pat.sub(repl, out)
    return out.strip()
