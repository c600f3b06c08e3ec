"""Wound-bed segmentation of colour images with an ONNX model.

"Wound bed" is the whole open wound inside its outline, as the FUSeg training
masks mark it (granulation, slough and necrosis included; not intact skin or
the healed rim).

A model is an ONNX file plus a description, read from ``MODEL.onnx.json``
beside it or, failing that, from the same keys in the ONNX metadata
(see :class:`ModelSpec`).  The default model ships in ``woundview/models/``
(CC BY-NC: non-commercial use only, see its JSON).

Two passes (``crop="auto"``, the default): the whole image is segmented at the
model's input size; where the wound found is small in the frame, a crop around
it is segmented again at (up to) full resolution and pasted back (where the
wounds found are far apart, each of the few largest gets a crop of its own).  A close-up
photograph whose wound fills the frame gets one pass; a D435 frame at 40–50 cm
gets two.  ``crop="none"`` is the first pass only; ``crop=(x, y)`` segments a
crop around a point (a tap in the app) and keeps the wound under it.

Mask cleaning (:func:`clean_mask`, the rule applied after every pass): holes
are filled, components smaller than ``min_area_fraction`` of the image (and
never below ``min_area_px``) are dropped as specks, and of the rest the largest
component is kept together with every component of at least ``keep_fraction``
(0.1) of its area — a second wound bed is kept, a stray false positive is not.

An empty mask is a valid answer ("no wound found"), not an error.
"""

from .captures import IMAGE_SUFFIXES, capture_masks, read_rgb_image, segment_capture
from .evidence import DEFAULT_REJECT, RejectRule, region_evidence
from .masks import CleanRule, Component, clean_mask, fill_holes
from .model import DEFAULT_MODEL_NAME, ModelSpec, default_model_path
from .segmenter import MIN_IMAGE_SIDE, SegmentationResult, Segmenter, parse_crop

__all__ = [
    "ModelSpec",
    "Component",
    "SegmentationResult",
    "Segmenter",
    "CleanRule",
    "RejectRule",
    "DEFAULT_REJECT",
    "region_evidence",
    "clean_mask",
    "fill_holes",
    "default_model_path",
    "read_rgb_image",
    "segment_capture",
    "capture_masks",
    "parse_crop",
    "IMAGE_SUFFIXES",
    "MIN_IMAGE_SIDE",
    "DEFAULT_MODEL_NAME",
]
