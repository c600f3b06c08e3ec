"""The result documents the commands write beside ``measurements.json``: typed, read and written in one place.

* :class:`ReconstructionRecord` — ``reconstruction.json`` (``woundview reconstruct``, ``woundview measure``),
  schema id :data:`RECONSTRUCTION_SCHEMA`;
* :class:`SegmentationSummary` — what ``woundview segment --json`` prints (the command writes mask PNGs and
  no JSON file; the summary carries no schema id, as it always has).

``measurements.json`` itself is :class:`Measurements` (``to_dict``/``from_dict``, schema id
:data:`MEASUREMENTS_SCHEMA`).  Each document has a published JSON Schema (draft 2020-12) in
``woundview/schemas/`` (:func:`woundview.schemas.load`).  ``from_dict`` raises
:class:`~woundview.errors.InputError` naming the file and the field; ``to_dict`` gives back the same keys in
the same order, so ``Record.from_dict(d).to_dict() == d`` for what the commands write.

Units as everywhere: metres and seconds in these files (``_m``, ``_s``), pixels where a name says ``px``.
``measurements.json`` is here too: :class:`Measurements` with its :class:`Quality` (per number,
:class:`MeasureQuality`), the keys (:data:`MEASUREMENT_KEYS`) and the status words.  :mod:`woundview.types`
re-exports them.  This module is low in the layering: it imports :mod:`woundview.errors` and
:mod:`woundview.io` only.
"""

from __future__ import annotations

import json
import math
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any, Literal

import numpy as np

from .errors import InputError
from .io import json_default

__all__ = [
    "RECONSTRUCTION_SCHEMA",
    "ReconstructionRecord",
    "SegmentedImage",
    "SegmentationSummary",
    "MEASUREMENTS_SCHEMA",
    "MEASUREMENT_KEYS",
    "MEASUREMENTS_CORE_KEYS",
    "MEASUREMENTS_REQUIRED_KEYS",
    "QUALITY_STATUSES",
    "STATUS_WORDS",
    "QualityStatus",
    "worse_status",
    "MeasureQuality",
    "Quality",
    "Measurements",
]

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


# ----------------------------------------------------------------------------- measurements.json

#: The schema id of ``measurements.json`` (its ``"schema"`` key); the published JSON Schema is
#: ``woundview/schemas/measurements.schema.json``.
MEASUREMENTS_SCHEMA = "woundview/measurements/1"

#: The measurement keys of ``measurements.json`` (all millimetre-based, each a number or null).
MEASUREMENT_KEYS = (
    "perimeter_mm",
    "area_mm2",
    "box_length_mm",
    "box_width_mm",
    "box_depth_mm",
    "length_mm",
    "width_mm",
    "max_depth_mm",
    "mean_depth_mm",
    "volume_mm3",
)


#: The keys every ``measurements.json`` begins with, in this order (what :class:`Measurements` types);
#: the keys after them are its ``extra`` (head_direction, other_beds, keyframes, masks, timings_s, versions…).
MEASUREMENTS_CORE_KEYS = ("schema", *MEASUREMENT_KEYS, "uncertainty", "area_sdc_mm2", "quality")
#: the keys every writer of ``measurements.json`` writes (``area_sdc_mm2`` is left out by the phantom's ground truth)
MEASUREMENTS_REQUIRED_KEYS = ("schema", *MEASUREMENT_KEYS, "uncertainty", "quality")


QualityStatus = Literal["ok", "low_confidence", "rejected"]
#: the quality words, least to most severe (the order a worst-of takes)
QUALITY_STATUSES: tuple[QualityStatus, ...] = typing.get_args(QualityStatus)
#: how each status reads to a person (the app, the report, the PDF)
STATUS_WORDS = {"ok": "OK", "low_confidence": "Low confidence", "rejected": "Rejected"}
_STATUS_ORDER = {s: i for i, s in enumerate(QUALITY_STATUSES)}


def _check_status(status: Any, where: str) -> None:
    if status not in _STATUS_ORDER:
        raise InputError(f"{where}: expected ok, low_confidence or rejected, got {status!r}")


def worse_status(a: QualityStatus, b: QualityStatus) -> QualityStatus:
    """The worse of two statuses (ok < low_confidence < rejected)."""
    return a if _STATUS_ORDER[a] >= _STATUS_ORDER[b] else b


@dataclass
class MeasureQuality:
    """The verdict on one number of :data:`MEASUREMENT_KEYS`: its status and the reasons that lowered it."""

    status: QualityStatus = "ok"
    reasons: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        _check_status(self.status, "measure quality status")
        if isinstance(self.reasons, (str, bytes)) or not isinstance(self.reasons, (list, tuple)):
            raise InputError(f"measure quality reasons: expected a list of strings, got {self.reasons!r}")
        self.reasons = [str(r) for r in self.reasons]

    def to_dict(self) -> dict:
        return {"status": self.status, "reasons": list(self.reasons)}


@dataclass
class Quality:
    """The verdict on a result: an overall status with its reasons, and one per number.

    ``by_measure`` maps every key of :data:`MEASUREMENT_KEYS` to a :class:`MeasureQuality`.  Keys
    left out (an older ``measurements.json`` has no ``by_measure`` at all) get the overall status and
    reasons: a number never reads better than what its file vouched for.  Invariants: no number is
    worse than the overall status, and the overall status is at least the worst number's (it may be
    lower only through a reason of the overall result that no number carries, which
    :meth:`downgrade` never makes).  A rejection is never partial: a rejected result has no numbers,
    so every number is rejected with it.
    """

    status: QualityStatus = "ok"
    reasons: list[str] = field(default_factory=list)
    by_measure: dict[str, MeasureQuality] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _check_status(self.status, "quality status")
        bm = {} if self.by_measure is None else self.by_measure
        if not isinstance(bm, dict):
            raise InputError(f"quality by_measure: expected an object keyed by measurement, got {bm!r}")
        unknown = sorted(set(bm) - set(MEASUREMENT_KEYS))
        if unknown:
            raise InputError(
                f"quality by_measure: {', '.join(map(repr, unknown))} not a measurement "
                f"(expected keys among {', '.join(MEASUREMENT_KEYS)})"
            )
        out: dict[str, MeasureQuality] = {}
        for k in MEASUREMENT_KEYS:
            v = bm.get(k)
            if v is None:
                v = MeasureQuality(self.status, list(self.reasons))
            elif isinstance(v, dict):
                try:
                    v = MeasureQuality(v.get("status", self.status), v.get("reasons", []))
                except (InputError, TypeError) as exc:
                    raise InputError(f"quality by_measure {k}: {exc}") from None
            elif not isinstance(v, MeasureQuality):
                raise InputError(f"quality by_measure {k}: expected an object with status and reasons, got {v!r}")
            if _STATUS_ORDER[v.status] > _STATUS_ORDER[self.status]:
                raise InputError(
                    f"quality by_measure {k}: status {v.status!r} is worse than the overall "
                    f"{self.status!r} (the overall status is the worst of the numbers')"
                )
            if self.status == "rejected" and v.status != "rejected":
                v = MeasureQuality("rejected", list(dict.fromkeys([*self.reasons, *v.reasons])))
            out[k] = v
        self.by_measure = out

    def downgrade(self, status: QualityStatus, reason: str, keys: Sequence[str] | None = None) -> None:
        """Lower the status of the numbers ``keys`` (None: every number) and the overall one — never
        raise them — and record why on each.  A rejection always applies to every number."""
        _check_status(status, "quality downgrade")
        if keys is None or status == "rejected":
            keys = MEASUREMENT_KEYS
        elif isinstance(keys, str):
            raise InputError(f"quality downgrade keys: expected a sequence of measurement keys, got {keys!r}")
        keys = tuple(keys)
        bad = [k for k in keys if k not in MEASUREMENT_KEYS]
        if bad or not keys:
            raise InputError(
                f"quality downgrade keys: expected one or more of {', '.join(MEASUREMENT_KEYS)}, got {list(keys)!r}"
            )
        self.status = worse_status(self.status, status)
        if reason not in self.reasons:
            self.reasons.append(reason)
        for k in keys:
            mq = self.by_measure[k]
            mq.status = worse_status(mq.status, status)
            if reason not in mq.reasons:
                mq.reasons.append(reason)

    def status_of(self, key: str) -> QualityStatus:
        """The status of one number (a key of :data:`MEASUREMENT_KEYS`)."""
        return self._of(key).status

    def reasons_of(self, key: str) -> list[str]:
        """The reasons that lowered one number's status (a copy)."""
        return list(self._of(key).reasons)

    def _of(self, key: str) -> MeasureQuality:
        if key not in self.by_measure:
            raise InputError(f"quality of {key!r}: not a measurement (expected one of {', '.join(MEASUREMENT_KEYS)})")
        return self.by_measure[key]

    def copy(self) -> Quality:
        return Quality(
            self.status,
            list(self.reasons),
            {k: MeasureQuality(v.status, list(v.reasons)) for k, v in self.by_measure.items()},
        )

    def to_dict(self) -> dict:
        return {
            "status": self.status,
            "reasons": list(self.reasons),
            "by_measure": {k: self.by_measure[k].to_dict() for k in MEASUREMENT_KEYS},
        }

    @classmethod
    def from_dict(cls, d: Any) -> Quality:
        """The ``quality`` object of a ``measurements.json``; one without ``by_measure`` (written before
        it existed) means every number has the overall status and reasons."""
        if not isinstance(d, dict):
            raise InputError(f"quality: expected an object with status and reasons, got {d!r}")
        reasons = d.get("reasons", [])
        if isinstance(reasons, (str, bytes)) or not isinstance(reasons, (list, tuple)):
            raise InputError(f"quality reasons: expected a list of strings, got {reasons!r}")
        return cls(d.get("status", "ok"), [str(r) for r in reasons], d.get("by_measure") or {})


@dataclass
class Measurements:
    """The clinical and reference-method numbers of one wound bed (edge units: mm, mm², mm³).

    A ``rejected`` quality forces every number to None: a number is never
    shown without a status that vouches for it.
    """

    perimeter_mm: float | None = None
    area_mm2: float | None = None
    box_length_mm: float | None = None
    box_width_mm: float | None = None
    box_depth_mm: float | None = None
    length_mm: float | None = None
    width_mm: float | None = None
    max_depth_mm: float | None = None
    mean_depth_mm: float | None = None
    volume_mm3: float | None = None
    uncertainty: dict[str, float | None] = field(default_factory=dict)
    area_sdc_mm2: float | None = None
    quality: Quality = field(default_factory=Quality)
    extra: dict[str, Any] = field(default_factory=dict)  # head_direction, other_beds, keyframes, timings, versions…

    def __post_init__(self) -> None:
        for k in MEASUREMENT_KEYS:
            v = getattr(self, k)
            if v is not None and not np.isfinite(v):
                raise InputError(f"measurement {k}: expected a finite number or None, got {v!r}")
        self.enforce_quality()

    def enforce_quality(self) -> None:
        if self.quality.status == "rejected":
            for k in MEASUREMENT_KEYS:
                setattr(self, k, None)
            self.uncertainty = {k: None for k in MEASUREMENT_KEYS}
            self.area_sdc_mm2 = None

    def values(self) -> dict[str, float | None]:
        return {k: (None if getattr(self, k) is None else float(getattr(self, k))) for k in MEASUREMENT_KEYS}

    def to_dict(self) -> dict:
        """The ``measurements.json`` document: :data:`MEASUREMENTS_CORE_KEYS` in order, then ``extra``."""
        self.enforce_quality()
        d: dict[str, Any] = {"schema": MEASUREMENTS_SCHEMA}
        d.update(self.values())
        d["uncertainty"] = {
            k: (None if self.uncertainty.get(k) is None else float(self.uncertainty[k])) for k in MEASUREMENT_KEYS
        }
        d["area_sdc_mm2"] = None if self.area_sdc_mm2 is None else float(self.area_sdc_mm2)
        d["quality"] = self.quality.to_dict()
        d.update(self.extra)
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, default=json_default)

    @classmethod
    def from_dict(cls, doc: Any, where: str = "measurements.json") -> Measurements:
        """A ``measurements.json`` document read back (``to_dict``'s inverse on what ``measure`` writes).

        Raises :class:`~woundview.errors.InputError` naming ``where`` (the file) and the field for a document
        that does not fit: not an object, another schema id, a key of :data:`MEASUREMENTS_REQUIRED_KEYS`
        missing, a number that is not a finite number or null, an uncertainty that is not an object of numbers
        or nulls, a quality without a known status.  A quality without ``by_measure`` (written before it
        existed) gives every number the overall status; a rejected result's numbers read as None (as
        :meth:`enforce_quality` makes them; the published schema requires them null).  Keys after the core ones are kept, in order, in ``extra``.
        """
        if not isinstance(doc, dict):
            raise InputError(f"{where}: expected a JSON object (a measurements.json document), got {_kind(doc)}")
        if doc.get("schema") != MEASUREMENTS_SCHEMA:
            raise InputError(f"{where}: schema is {doc.get('schema')!r}, expected {MEASUREMENTS_SCHEMA!r}")
        missing = [k for k in MEASUREMENTS_REQUIRED_KEYS if k not in doc]
        if missing:
            raise InputError(f"{where}: missing {', '.join(missing)} (a measurement that was not made is null)")
        for k in (*MEASUREMENT_KEYS, "area_sdc_mm2"):
            _check_number(doc.get(k), f"{where}: {k}")
        u = doc.get("uncertainty")
        if u is not None and not isinstance(u, dict):
            raise InputError(f"{where}: uncertainty is {_kind(u)}, expected an object keyed by measurement")
        for k, v in (u or {}).items():
            _check_number(v, f"{where}: uncertainty.{k}")
        q = doc.get("quality")
        if not isinstance(q, dict) or q.get("status") not in _STATUS_ORDER:
            got = q.get("status") if isinstance(q, dict) else q
            raise InputError(f"{where}: quality.status must be ok, low_confidence or rejected, got {got!r}")
        if not isinstance(q.get("reasons", []), list):
            raise InputError(f"{where}: quality.reasons must be a list, got {_kind(q.get('reasons'))}")
        try:
            quality = Quality.from_dict(q)
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None
        return cls(
            **{k: doc.get(k) for k in MEASUREMENT_KEYS},
            uncertainty=dict(u or {}),
            area_sdc_mm2=doc.get("area_sdc_mm2"),
            quality=quality,
            extra={k: v for k, v in doc.items() if k not in MEASUREMENTS_CORE_KEYS},
        )


def _check_number(v: Any, where: str) -> None:
    """A measurement's value in a document: a finite number (not a bool) or null."""
    if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v)):
        raise InputError(f"{where} is {v!r}, expected a finite number or null")
