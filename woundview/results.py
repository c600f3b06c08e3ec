"""The result documents the commands write beside ``measurements.json``: typed, read and written in one place.

* :class:`ReconstructionRecord` — ``reconstruction.json`` (``woundview reconstruct``, ``woundview measure``),
  schema id :data:`RECONSTRUCTION_SCHEMA`;
* :class:`SegmentationSummary` — what ``woundview segment --json`` prints (the command writes mask PNGs and
  no JSON file; the summary carries no schema id, as it always has).

``measurements.json`` itself is :class:`woundview.types.Measurements` (``to_dict``/``from_dict``, schema id
:data:`woundview.types.MEASUREMENTS_SCHEMA`).  Each document has a published JSON Schema (draft 2020-12) in
``woundview/schemas/`` (:func:`woundview.schemas.load`).  ``from_dict`` raises
:class:`~woundview.errors.InputError` naming the file and the field; ``to_dict`` gives back the same keys in
the same order, so ``Record.from_dict(d).to_dict() == d`` for what the commands write.

Units as everywhere: metres and seconds in these files (``_m``, ``_s``), pixels where a name says ``px``.
This module is low in the layering: it imports :mod:`woundview.errors` only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

from .errors import InputError

__all__ = ["RECONSTRUCTION_SCHEMA", "ReconstructionRecord", "SegmentedImage", "SegmentationSummary"]

#: The schema id of ``reconstruction.json`` (its ``"schema"`` key); JSON Schema: ``reconstruction.schema.json``.
RECONSTRUCTION_SCHEMA = "woundview/reconstruction/1"


def _kind(v: Any) -> str:
    return "null" if v is None else f"{type(v).__name__} {v!r}"[:80]


def _int(v: Any, where: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise InputError(f"{where} is {_kind(v)}, expected an integer")
    return v


def _number(v: Any, where: str, *, null: bool = False) -> float | None:
    if v is None and null:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise InputError(f"{where} is {_kind(v)}, expected a finite number{' or null' if null else ''}")
    return v


def _str(v: Any, where: str, *, null: bool = False) -> str | None:
    if v is None and null:
        return None
    if not isinstance(v, str):
        raise InputError(f"{where} is {_kind(v)}, expected a string{' or null' if null else ''}")
    return v


def _obj(v: Any, where: str, *, null: bool = False) -> dict | None:
    if v is None and null:
        return None
    if not isinstance(v, dict):
        raise InputError(f"{where} is {_kind(v)}, expected an object{' or null' if null else ''}")
    return v


def _list(v: Any, where: str) -> list:
    if not isinstance(v, list):
        raise InputError(f"{where} is {_kind(v)}, expected a list")
    return v


def _required(doc: dict, keys: tuple[str, ...], where: str) -> None:
    missing = [k for k in keys if k not in doc]
    if missing:
        raise InputError(f"{where}: missing {', '.join(missing)}")


# -- reconstruction.json -----------------------------------------------------------------------------
@dataclass
class ReconstructionRecord:
    """``reconstruction.json``: how the surface was made (metres, seconds; reference camera frame).

    reference_frame: 0-based index of the reference keyframe in the capture's frame order.
    registration, mesher: the methods used (None where the reconstruction had no config).
    keyframes: every keyframe, the reference first (``KeyframeResult.to_dict``: index, kept, reason, method,
    fitness, rmse_m, T_reference_keyframe 4×4, warnings, and optional refinement/marker details).
    kept_frames, dropped: the kept frame indices; the dropped ones with their reason.
    timings_s: seconds per stage.  fit_residual_m: the surface fit's RMS residual (None for some meshers).
    points, points_per_keyframe: the fused cloud's size.  rim_steepness: the rim's statistics (None without
    masks).  region: the wound region (``centre_m``, ``wound_radius_m``, ``crop_radius_m``).  mesh: its
    vertex and face counts, its frame and the mesher's own details.  warnings: for the user.
    registration_pairs: odometry's pose-graph pairs.
    """

    reference_frame: int
    registration: str | None
    mesher: str | None
    keyframes: list[dict]
    kept_frames: list[int]
    dropped: list[dict]
    timings_s: dict[str, float]
    fit_residual_m: float | None
    points: int
    points_per_keyframe: dict[str, int]
    rim_steepness: dict | None
    region: dict
    mesh: dict
    warnings: list[str] = field(default_factory=list)
    registration_pairs: list[dict] = field(default_factory=list)

    def to_dict(self) -> dict:
        """The document: ``schema`` first, then the fields in their order (the order the file has)."""
        return {"schema": RECONSTRUCTION_SCHEMA, **{f.name: getattr(self, f.name) for f in fields(self)}}

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """Every key of the document, in order (all required)."""
        return ("schema", *(f.name for f in fields(cls)))

    @classmethod
    def from_dict(cls, doc: Any, where: str = "reconstruction.json") -> ReconstructionRecord:
        if not isinstance(doc, dict):
            raise InputError(f"{where}: expected a JSON object (a reconstruction.json document), got {_kind(doc)}")
        if doc.get("schema") != RECONSTRUCTION_SCHEMA:
            raise InputError(f"{where}: schema is {doc.get('schema')!r}, expected {RECONSTRUCTION_SCHEMA!r}")
        _required(doc, cls.keys(), where)
        _int(doc["reference_frame"], f"{where}: reference_frame")
        _str(doc["registration"], f"{where}: registration", null=True)
        _str(doc["mesher"], f"{where}: mesher", null=True)
        for i, k in enumerate(_list(doc["keyframes"], f"{where}: keyframes")):
            w = f"{where}: keyframes[{i}]"
            _required(_obj(k, w), ("index", "kept", "T_reference_keyframe"), w)
            _int(k["index"], f"{w}.index")
            if not isinstance(k["kept"], bool):
                raise InputError(f"{w}.kept is {_kind(k['kept'])}, expected true or false")
            T = k["T_reference_keyframe"]
            if not (isinstance(T, list) and len(T) == 4 and all(isinstance(r, list) and len(r) == 4 for r in T)):
                raise InputError(f"{w}.T_reference_keyframe: expected a 4×4 list of numbers, got {_kind(T)}")
            for r in T:
                for v in r:
                    _number(v, f"{w}.T_reference_keyframe")
            _str(k.get("reason"), f"{w}.reason", null=True)
            for n in ("fitness", "rmse_m"):
                _number(k.get(n), f"{w}.{n}", null=True)
        for i, v in enumerate(_list(doc["kept_frames"], f"{where}: kept_frames")):
            _int(v, f"{where}: kept_frames[{i}]")
        for i, d in enumerate(_list(doc["dropped"], f"{where}: dropped")):
            w = f"{where}: dropped[{i}]"
            _required(_obj(d, w), ("index", "reason"), w)
            _int(d["index"], f"{w}.index")
        for k, v in _obj(doc["timings_s"], f"{where}: timings_s").items():
            _number(v, f"{where}: timings_s.{k}")
        _number(doc["fit_residual_m"], f"{where}: fit_residual_m", null=True)
        _int(doc["points"], f"{where}: points")
        for k, v in _obj(doc["points_per_keyframe"], f"{where}: points_per_keyframe").items():
            _int(v, f"{where}: points_per_keyframe.{k}")
        _obj(doc["rim_steepness"], f"{where}: rim_steepness", null=True)
        region = _obj(doc["region"], f"{where}: region")
        _required(region, ("centre_m", "wound_radius_m", "crop_radius_m"), f"{where}: region")
        mesh = _obj(doc["mesh"], f"{where}: mesh")
        _required(mesh, ("vertices", "faces", "frame"), f"{where}: mesh")
        _int(mesh["vertices"], f"{where}: mesh.vertices")
        _int(mesh["faces"], f"{where}: mesh.faces")
        for i, v in enumerate(_list(doc["warnings"], f"{where}: warnings")):
            _str(v, f"{where}: warnings[{i}]")
        for i, p in enumerate(_list(doc["registration_pairs"], f"{where}: registration_pairs")):
            _obj(p, f"{where}: registration_pairs[{i}]")
        return cls(**{f.name: doc[f.name] for f in fields(cls)})


# -- woundview segment --json ------------------------------------------------------------------------
@dataclass
class SegmentedImage:
    """One image of ``woundview segment``: its size (px), the wound found in it and how.

    wound_px, wound_fraction: the mask's wound pixels and their fraction of the image (0..1).
    components: the wound regions kept.  passes: 1, or 2 with a full-resolution crop pass.  crop: that crop
    ``[x0, y0, x1, y1]`` in pixels (None without one).  rejected_regions: regions the evidence test dropped.
    markers_excluded: fiducial markers blanked out.  regions: each kept region's evidence
    (``woundview.segmentation.region_evidence``: area_fraction, probabilities, contrast ΔE, centroid px).
    """

    name: str
    width: int
    height: int
    wound_px: int
    wound_fraction: float
    components: int
    passes: int
    crop: list[int] | None
    rejected_regions: int
    markers_excluded: int
    regions: list[dict]

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, doc: Any, where: str = "image") -> SegmentedImage:
        _required(_obj(doc, where), tuple(f.name for f in fields(cls)), where)
        _str(doc["name"], f"{where}.name")
        for n in ("width", "height", "wound_px", "components", "passes", "rejected_regions", "markers_excluded"):
            _int(doc[n], f"{where}.{n}")
        _number(doc["wound_fraction"], f"{where}.wound_fraction")
        if doc["crop"] is not None:
            c = _list(doc["crop"], f"{where}.crop")
            if len(c) != 4:
                raise InputError(f"{where}.crop: expected [x0, y0, x1, y1], got {c!r}")
            for v in c:
                _int(v, f"{where}.crop")
        for i, r in enumerate(_list(doc["regions"], f"{where}.regions")):
            _obj(r, f"{where}.regions[{i}]")
        return cls(**{f.name: doc[f.name] for f in fields(cls)})


@dataclass
class SegmentationSummary:
    """``woundview segment --json``: the model used (its file, name and licence), the mask folder and each image."""

    model: str
    model_name: str
    licence: str
    out: str
    images: list[SegmentedImage] = field(default_factory=list)

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["images"] = [im.to_dict() for im in self.images]
        return d

    @classmethod
    def from_dict(cls, doc: Any, where: str = "segment --json") -> SegmentationSummary:
        if not isinstance(doc, dict):
            raise InputError(f"{where}: expected a JSON object (a segmentation summary), got {_kind(doc)}")
        _required(doc, tuple(f.name for f in fields(cls)), where)
        for n in ("model", "model_name", "licence", "out"):
            _str(doc[n], f"{where}: {n}")
        images = [
            SegmentedImage.from_dict(im, f"{where}: images[{i}]")
            for i, im in enumerate(_list(doc["images"], f"{where}: images"))
        ]
        return cls(doc["model"], doc["model_name"], doc["licence"], doc["out"], images)
