"""Typed data passed between the pipeline stages.

Conventions (see ``docs/conventions.md``): metres, radians and seconds inside;
OpenCV camera axes (+X right, +Y down, +Z forward); poses named
``T_target_source`` so that ``apply(T_world_camera, points_camera)`` reads
right; integer pixel coordinates are pixel centres.

Every class validates its arrays at construction and raises
:class:`~woundview.errors.InputError` saying what was expected and what came.
"""

from __future__ import annotations

import json
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .errors import InputError
from .io import atomic_write_bytes, json_default

__all__ = [
    "CameraIntrinsics",
    "RGBDFrame",
    "Capture",
    "Pose",
    "Mesh",
    "WoundLabels",
    "Quality",
    "MeasureQuality",
    "Measurements",
    "MEASUREMENT_KEYS",
    "MEASUREMENTS_SCHEMA",
    "MEASUREMENTS_CORE_KEYS",
    "MEASUREMENTS_REQUIRED_KEYS",
]


def _check_array(
    name: str, a: Any, *, ndim: int | None = None, shape: tuple | None = None, dtype: Any = None
) -> np.ndarray:
    if not isinstance(a, np.ndarray):
        raise InputError(f"{name}: expected a numpy array, got {type(a).__name__}")
    if ndim is not None and a.ndim != ndim:
        raise InputError(f"{name}: expected {ndim} dimensions, got shape {a.shape}")
    if shape is not None:
        for _i, (want, got) in enumerate(zip(shape, a.shape)):
            if want is not None and want != got:
                raise InputError(f"{name}: expected shape {shape} (None = any), got {a.shape}")
    if dtype is not None and a.dtype != np.dtype(dtype):
        raise InputError(f"{name}: expected dtype {np.dtype(dtype)}, got {a.dtype}")
    return a


@dataclass(frozen=True)
class CameraIntrinsics:
    """A pinhole camera; (cx, cy) in pixels with integer coordinates at pixel centres."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        for n in ("width", "height"):
            v = getattr(self, n)
            if not isinstance(v, (int, np.integer)) or v <= 0:
                raise InputError(f"intrinsics {n}: expected a positive integer, got {v!r}")
        for n in ("fx", "fy"):
            v = getattr(self, n)
            if not np.isfinite(v) or v <= 0:
                raise InputError(f"intrinsics {n}: expected a positive focal length in pixels, got {v!r}")
        for n in ("cx", "cy"):
            if not np.isfinite(getattr(self, n)):
                raise InputError(f"intrinsics {n}: expected a finite number, got {getattr(self, n)!r}")

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_K(cls, K: np.ndarray, width: int, height: int) -> CameraIntrinsics:
        K = np.asarray(K, dtype=float)
        if K.shape != (3, 3):
            raise InputError(f"intrinsic matrix: expected 3x3, got {K.shape}")
        return cls(int(width), int(height), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))

    def scaled(self, factor: float) -> CameraIntrinsics:
        """Intrinsics of the image resized by ``factor`` (pixel centres kept consistent)."""
        w, h = int(round(self.width * factor)), int(round(self.height * factor))
        sx, sy = w / self.width, h / self.height
        return CameraIntrinsics(
            w, h, self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5
        )

    def to_open3d_json(self) -> dict:
        """Open3D's PinholeCameraIntrinsic JSON (column-major ``intrinsic_matrix``)."""
        return {
            "width": self.width,
            "height": self.height,
            "intrinsic_matrix": [float(v) for v in self.K.T.reshape(-1)],
        }

    def backproject(self, u: np.ndarray, v: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Pixel coordinates (centres) and depth in metres → points (N, 3) in the camera frame."""
        x = (np.asarray(u, float) - self.cx) / self.fx * z
        y = (np.asarray(v, float) - self.cy) / self.fy * z
        return np.stack([x, y, np.asarray(z, float)], axis=-1)

    def project(self, points_camera: np.ndarray) -> np.ndarray:
        """Points (N, 3) in the camera frame → pixel coordinates (N, 2) (u, v)."""
        p = np.asarray(points_camera, float)
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.stack([self.fx * p[..., 0] / z + self.cx, self.fy * p[..., 1] / z + self.cy], axis=-1)


@dataclass
class RGBDFrame:
    """One colour image with depth aligned to it.

    ``color`` is uint8 H×W×3 in **RGB** order; ``depth_m`` float32 H×W in metres
    with 0 where there is no reading; ``index`` is the 0-based position in the
    capture; ``name`` is the stem used to name this frame's mask file.
    """

    color: np.ndarray
    depth_m: np.ndarray
    index: int
    timestamp_s: float = 0.0
    name: str = ""

    def __post_init__(self) -> None:
        _check_array("frame color", self.color, ndim=3, shape=(None, None, 3), dtype=np.uint8)
        _check_array("frame depth_m", self.depth_m, ndim=2, dtype=np.float32)
        if self.color.shape[:2] != self.depth_m.shape:
            raise InputError(
                f"frame {self.index}: colour is {self.color.shape[1]}x{self.color.shape[0]} "
                f"but depth is {self.depth_m.shape[1]}x{self.depth_m.shape[0]}; expected the same size"
            )
        if self.index < 0:
            raise InputError(f"frame index: expected >= 0, got {self.index}")
        if not self.name:
            self.name = f"{self.index:06d}"

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth_m.shape  # (H, W)

    def valid_depth_fraction(self) -> float:
        return float(np.count_nonzero(self.depth_m > 0)) / self.depth_m.size


@dataclass
class Capture:
    """An ordered sequence of aligned RGB-D frames from one source.

    ``masks`` maps a frame index to a boolean H×W wound mask where the source
    provided one.  ``complete`` is False for a capture cut short by a failure:
    such a capture is never treated as a finished sweep.
    """

    frames: list[RGBDFrame]
    intrinsics: CameraIntrinsics
    source_kind: str = "memory"
    source_path: str = ""
    depth_scale: float = 1000.0  # depth units per metre (Open3D's convention)
    device: dict[str, str] = field(default_factory=dict)
    masks: dict[int, np.ndarray] = field(default_factory=dict)
    complete: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.intrinsics, CameraIntrinsics):
            raise InputError(f"capture intrinsics: expected CameraIntrinsics, got {type(self.intrinsics).__name__}")
        size = (self.intrinsics.height, self.intrinsics.width)
        for i, f in enumerate(self.frames):
            if f.shape != size:
                raise InputError(
                    f"capture frame {i} ({f.name}): expected {size[1]}x{size[0]} like the intrinsics, "
                    f"got {f.shape[1]}x{f.shape[0]}"
                )
        for k, m in self.masks.items():
            _check_array(f"mask of frame {k}", m, ndim=2, shape=size)
            if m.dtype != bool:
                raise InputError(f"mask of frame {k}: expected dtype bool, got {m.dtype}")

    @classmethod
    def read_from(cls, source: Any, frames: list[RGBDFrame], *, path: str | None = None, **fields: Any) -> Capture:
        """The capture a frame source read: its intrinsics, kind, path (``source.path`` unless given) and metadata
        (as ``device``); ``fields`` sets the rest (depth_scale, masks, complete)."""
        where = str(getattr(source, "path", "")) if path is None else path
        return cls(
            frames,
            source.intrinsics,
            source_kind=source.kind,
            source_path=where,
            device=dict(source.metadata),
            **fields,
        )

    def __len__(self) -> int:
        return len(self.frames)

    def frame_by_index(self, index: int) -> RGBDFrame:
        for f in self.frames:
            if f.index == index:
                return f
        raise InputError(f"frame {index}: not in this capture (it has {len(self.frames)} frames)")


@dataclass(frozen=True)
class Pose:
    """A rigid transform ``T_target_source`` (4×4, metres) with its frame names."""

    matrix: np.ndarray
    target: str = "target"
    source: str = "source"

    def __post_init__(self) -> None:
        m = np.asarray(self.matrix, dtype=float)
        if m.shape != (4, 4):
            raise InputError(f"pose {self.name}: expected a 4x4 matrix, got shape {m.shape}")
        if not np.all(np.isfinite(m)):
            raise InputError(f"pose {self.name}: matrix has non-finite entries")
        R = m[:3, :3]
        err = np.abs(R @ R.T - np.eye(3)).max()
        if err > 1e-5 or abs(np.linalg.det(R) - 1) > 1e-5 or np.abs(m[3] - [0, 0, 0, 1]).max() > 1e-9:
            raise InputError(
                f"pose {self.name}: expected a rigid transform (orthonormal rotation, det 1, "
                f"last row 0 0 0 1); orthonormality error {err:.2e}"
            )
        object.__setattr__(self, "matrix", m)

    @property
    def name(self) -> str:
        return f"T_{self.target}_{self.source}"

    @property
    def R(self) -> np.ndarray:
        return self.matrix[:3, :3]

    @property
    def t(self) -> np.ndarray:
        return self.matrix[:3, 3]

    def inverse(self) -> Pose:
        return Pose(invert_rigid(self.matrix), target=self.source, source=self.target)

    def __matmul__(self, other: Pose) -> Pose:
        if self.source != other.target:
            raise InputError(f"cannot compose {self.name} with {other.name}: frames do not chain")
        return Pose(self.matrix @ other.matrix, target=self.target, source=other.source)

    def apply(self, points_source: np.ndarray) -> np.ndarray:
        return apply(self.matrix, points_source)


def invert_rigid(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def apply(T_target_source: np.ndarray, points_source: np.ndarray) -> np.ndarray:
    """Map points (N, 3) from the source frame into the target frame."""
    p = np.asarray(points_source, float)
    return p @ T_target_source[:3, :3].T + T_target_source[:3, 3]


@dataclass
class Mesh:
    """A triangle mesh in metres, in the frame named by ``frame`` (default: the reference camera)."""

    vertices_m: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray | None = None  # uint8 (N, 3) RGB
    frame: str = "reference_camera"

    def __post_init__(self) -> None:
        self.vertices_m = np.ascontiguousarray(
            _check_array("mesh vertices", np.asarray(self.vertices_m, dtype=float), ndim=2, shape=(None, 3))
        )
        faces = np.asarray(self.faces)
        if faces.size == 0:
            faces = faces.reshape(0, 3)
        _check_array("mesh faces", faces, ndim=2, shape=(None, 3))
        if faces.size and not np.issubdtype(faces.dtype, np.integer):
            raise InputError(f"mesh faces: expected integer indices, got {faces.dtype}")
        faces = faces.astype(np.int64)
        if faces.size and (faces.min() < 0 or faces.max() >= len(self.vertices_m)):
            raise InputError(
                f"mesh faces: indices must be in [0, {len(self.vertices_m)}), got [{faces.min()}, {faces.max()}]"
            )
        self.faces = faces
        if self.vertex_colors is not None:
            _check_array(
                "mesh vertex colours", self.vertex_colors, ndim=2, shape=(len(self.vertices_m), 3), dtype=np.uint8
            )

    @property
    def n_vertices(self) -> int:
        return len(self.vertices_m)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    def face_areas_m2(self) -> np.ndarray:
        tri = self.vertices_m[self.faces]
        return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)

    def transformed(self, T_target_source: np.ndarray, frame: str) -> Mesh:
        return Mesh(
            apply(T_target_source, self.vertices_m),
            self.faces.copy(),
            None if self.vertex_colors is None else self.vertex_colors.copy(),
            frame,
        )

    def to_trimesh(self):
        import trimesh

        colors = None
        if self.vertex_colors is not None:
            colors = np.concatenate([self.vertex_colors, np.full((self.n_vertices, 1), 255, np.uint8)], axis=1)
        return trimesh.Trimesh(self.vertices_m, self.faces, vertex_colors=colors, process=False)

    @classmethod
    def from_trimesh(cls, tm, frame: str = "reference_camera") -> Mesh:
        colors = None
        vc = getattr(tm.visual, "vertex_colors", None)
        if vc is not None and len(vc) == len(tm.vertices):
            colors = np.asarray(vc)[:, :3].astype(np.uint8)
        return cls(np.asarray(tm.vertices, float), np.asarray(tm.faces, np.int64), colors, frame)

    def save_ply(self, path: str | Path) -> None:
        """Binary PLY, metres, vertex colours when present."""
        atomic_write_bytes(Path(path), self.ply_bytes())

    def ply_bytes(self) -> bytes:
        """The binary little-endian PLY of :meth:`save_ply`: float32 x y z (+ uchar red green blue alpha), faces
        as uchar-counted int32 triples — the layout trimesh's export wrote, made here because importing trimesh
        cost ``measure`` 0.75 s of CPU for this alone."""
        V = np.asarray(self.vertices_m, "<f4").reshape(-1, 3)
        F = np.asarray(self.faces).reshape(-1, 3)
        fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
        props = ["property float x", "property float y", "property float z"]
        if self.vertex_colors is not None:
            fields += [("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1")]
            props += ["property uchar red", "property uchar green", "property uchar blue", "property uchar alpha"]
        vert = np.empty(len(V), dtype=fields)
        vert["x"], vert["y"], vert["z"] = V[:, 0], V[:, 1], V[:, 2]
        if self.vertex_colors is not None:
            C = np.asarray(self.vertex_colors, np.uint8).reshape(-1, 3)
            vert["red"], vert["green"], vert["blue"], vert["alpha"] = C[:, 0], C[:, 1], C[:, 2], 255
        face = np.empty(len(F), dtype=[("n", "u1"), ("i", "<i4", (3,))])
        face["n"], face["i"] = 3, F
        header = (
            "\n".join(
                [
                    "ply",
                    "format binary_little_endian 1.0",
                    "comment woundview",
                    f"element vertex {len(V)}",
                    *props,
                    f"element face {len(F)}",
                    "property list uchar int vertex_indices",
                    "end_header",
                ]
            )
            + "\n"
        )
        return header.encode("ascii") + vert.tobytes() + face.tobytes()

    @classmethod
    def load_ply(cls, path: str | Path, frame: str = "reference_camera") -> Mesh:
        import trimesh

        from .errors import CaptureError

        p = Path(path)
        if not p.is_file():
            raise CaptureError(f"{p}: mesh file not found")
        try:
            # not force="mesh": that goes through a Scene and its to_mesh(), 18x slower for a 180k-vertex
            # surface (0.97 s vs 0.055 s, loaded), the same vertices, faces and colours
            tm = trimesh.load(p, file_type="ply", process=False)
            if not isinstance(tm, trimesh.Trimesh):
                tm = trimesh.load(p, file_type="ply", process=False, force="mesh")
        except Exception as exc:  # trimesh raises many types on a damaged file
            raise CaptureError(f"{p}: not a readable PLY mesh ({exc})") from exc
        if len(tm.vertices) == 0:
            raise CaptureError(f"{p}: the mesh has no vertices")
        return cls.from_trimesh(tm, frame)


@dataclass
class WoundLabels:
    """Per-face and per-vertex wound labels of a mesh (True = wound bed)."""

    face_labels: np.ndarray
    vertex_labels: np.ndarray
    vertex_votes: np.ndarray | None = None  # fraction of neighbours that voted wound, 0..1

    def __post_init__(self) -> None:
        _check_array("face labels", self.face_labels, ndim=1, dtype=bool)
        _check_array("vertex labels", self.vertex_labels, ndim=1, dtype=bool)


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


def _kind(v: Any) -> str:
    return "null" if v is None else f"{type(v).__name__} {v!r}"[:80]


def _check_number(v: Any, where: str) -> None:
    """A measurement's value in a document: a finite number (not a bool) or null."""
    if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v)):
        raise InputError(f"{where} is {v!r}, expected a finite number or null")
