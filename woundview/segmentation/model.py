"""A segmentation model's description (:class:`ModelSpec`, from ``MODEL.onnx.json`` or the ONNX metadata), its
session, and where the default model ships."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..errors import SegmentationError
from ..seg_uncertainty import edge_scales

DEFAULT_MODEL_NAME = "woundview-fuseg-lite0-unet.onnx"

OutputKind = Literal["logits", "probability", "mask"]


# ----------------------------------------------------------------------------- model description


@dataclass(frozen=True)
class ModelSpec:
    """How to feed a segmentation model and read its output (the ``MODEL.onnx.json`` keys).

    ``input_size``  [h, w] the image (or crop) is resized to.
    ``channel_order``  ``"RGB"`` or ``"BGR"``.
    ``mean``, ``std``  per channel (in ``channel_order``), on 0–1 pixel values: x = (v/255 − mean)/std.
    ``output``  ``"logits"`` (N×C×h×w per-class scores at any resolution: upsampled bilinearly,
        softmax over classes; wound = argmax is ``wound_class``), ``"probability"`` (wound
        probability 0–1, N×C×h×w with channel ``wound_class``, or N×h×w; wound = p > ``threshold``)
        or ``"mask"`` (a class-index / 0–1 map, N×h×w or N×1×h×w; wound = value == ``wound_class``;
        upsampled nearest).
    ``wound_class``  class index (or channel) of the wound bed.
    ``threshold``  for ``probability`` outputs.
    ``licence``, ``training_data``  what the weights may be used for and what they were trained on.
    ``name``, ``version``  shown with results.  Other keys are kept in ``extra`` (``flip``: true asks
    :class:`Segmenter` to average with the mirrored image by default).
    """

    input_size: tuple[int, int]
    channel_order: Literal["RGB", "BGR"] = "RGB"
    mean: tuple[float, float, float] = (0.485, 0.456, 0.406)
    std: tuple[float, float, float] = (0.229, 0.224, 0.225)
    output: OutputKind = "logits"
    wound_class: int = 1
    threshold: float = 0.5
    licence: str = "unknown"
    training_data: Any = None
    name: str = "model"
    version: str = ""
    extra: dict = field(default_factory=dict, compare=False, repr=False)

    KEYS = (
        "input_size",
        "channel_order",
        "mean",
        "std",
        "output",
        "wound_class",
        "threshold",
        "licence",
        "training_data",
        "name",
        "version",
    )

    @classmethod
    def from_dict(cls, d: dict, source: str = "model description") -> ModelSpec:
        """Validate a description; ``source`` names the file in error messages."""
        if not isinstance(d, dict):
            raise SegmentationError(f"{source}: expected a JSON object, got {type(d).__name__}")
        if "input_size" not in d:
            raise SegmentationError(f"{source}: missing 'input_size' [h, w]")
        try:
            size = d["input_size"]
            if isinstance(size, str):
                size = [int(v) for v in size.replace("x", ",").split(",")]
            h, w = (int(v) for v in size)
        except (TypeError, ValueError) as exc:
            raise SegmentationError(f"{source}: 'input_size' must be [h, w] integers, got {d['input_size']!r}") from exc
        if h < 8 or w < 8 or h > 8192 or w > 8192:
            raise SegmentationError(f"{source}: 'input_size' {h}x{w} is out of range (8..8192)")
        order = str(d.get("channel_order", "RGB")).upper()
        if order not in ("RGB", "BGR"):
            raise SegmentationError(f"{source}: 'channel_order' must be RGB or BGR, got {d.get('channel_order')!r}")
        out = {}
        for key, default in (("mean", cls.mean), ("std", cls.std)):
            v = d.get(key, default)
            try:
                v = tuple(float(x) for x in (v if not np.isscalar(v) else [v] * 3))
            except (TypeError, ValueError) as exc:
                raise SegmentationError(f"{source}: '{key}' must be 3 numbers, got {v!r}") from exc
            if len(v) != 3 or not all(np.isfinite(v)):
                raise SegmentationError(f"{source}: '{key}' must be 3 finite numbers, got {v!r}")
            out[key] = v
        if any(s <= 0 for s in out["std"]):
            raise SegmentationError(f"{source}: 'std' must be positive, got {out['std']}")
        kind = str(d.get("output", "logits")).lower()
        if kind not in ("logits", "probability", "mask"):
            raise SegmentationError(f"{source}: 'output' must be logits, probability or mask, got {d.get('output')!r}")
        try:
            wc = int(d.get("wound_class", 1))
            thr = float(d.get("threshold", 0.5))
        except (TypeError, ValueError) as exc:
            raise SegmentationError(
                f"{source}: 'wound_class' must be an integer and 'threshold' a number ({exc})"
            ) from exc
        if wc < 0:
            raise SegmentationError(f"{source}: 'wound_class' must be >= 0, got {wc}")
        if "detect_threshold" in d:
            try:
                det = float(d["detect_threshold"])
            except (TypeError, ValueError) as exc:
                raise SegmentationError(
                    f"{source}: 'detect_threshold' must be a number, got {d['detect_threshold']!r}"
                ) from exc
            if not 0.0 < det <= 1.0:
                raise SegmentationError(f"{source}: 'detect_threshold' must be in (0, 1], got {det}")
        if not 0.0 <= thr <= 1.0:
            raise SegmentationError(f"{source}: 'threshold' must be in 0..1, got {thr}")
        extra = {k: v for k, v in d.items() if k not in cls.KEYS}
        try:  # the model's edge σ calibration (woundview.seg_uncertainty), checked here so a bad one is named at load
            edge_scales(extra.get("edge_sigma_scale"), source)
        except ValueError as exc:
            raise SegmentationError(str(exc)) from exc
        return cls(
            input_size=(h, w),
            channel_order=order,
            mean=out["mean"],
            std=out["std"],
            output=kind,
            wound_class=wc,
            threshold=thr,
            licence=str(d.get("licence", "unknown")),
            training_data=d.get("training_data"),
            name=str(d.get("name", "model")),
            version=str(d.get("version", "")),
            extra=extra,
        )

    @classmethod
    def load(cls, model_path: str | Path) -> ModelSpec:
        """``MODEL.onnx.json`` beside the model, else the ONNX metadata (values plain or JSON-encoded)."""
        p = Path(model_path)
        side = p.with_name(p.name + ".json")
        if side.is_file():
            try:
                d = json.loads(side.read_text())
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise SegmentationError(f"{side}: not valid JSON ({exc})") from exc
            return cls.from_dict(d, str(side))
        meta = _onnx_metadata(p)
        if "input_size" not in meta:
            raise SegmentationError(
                f"{p}: no model description: expected {side.name} beside it or "
                f"'input_size' (and the other keys) in the ONNX metadata"
            )
        d = {}
        for k, v in meta.items():
            try:
                d[k] = json.loads(v)
            except (json.JSONDecodeError, TypeError):
                d[k] = v
        return cls.from_dict(d, f"{p} (ONNX metadata)")

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.KEYS}
        d["input_size"] = list(self.input_size)
        d["mean"], d["std"] = list(self.mean), list(self.std)
        return {**d, **self.extra}


def _onnx_metadata(path: Path) -> dict[str, str]:

    sess = _open_session(path, ["CPUExecutionProvider"])
    return dict(sess.get_modelmeta().custom_metadata_map)


def _open_session(path: Path, providers: Sequence[str]):
    import onnxruntime as ort

    if not path.is_file():
        raise SegmentationError(f"{path}: segmentation model file not found")
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    # idle intra-op threads wait instead of spinning: the same outputs bit for bit at 40-55 % of the CPU time
    # (4 keyframes' `segment`, 2 shared cores, loaded: 0.70-0.92 s -> 0.35-0.38 s; docs/reconstruction.md)
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        return ort.InferenceSession(str(path), sess_options=opts, providers=list(providers))
    except Exception as exc:  # onnxruntime raises its own Fail/InvalidProtobuf types
        raise SegmentationError(f"{path}: not a readable ONNX model ({str(exc).splitlines()[0][:200]})") from exc


def default_model_path() -> Path:
    """The model shipped in ``woundview/models/``."""
    from ..resources import models_dir

    return models_dir() / DEFAULT_MODEL_NAME
