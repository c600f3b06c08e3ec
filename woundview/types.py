"""Typed data passed between the pipeline stages.

Conventions (see ``docs/conventions.md``): metres, radians and seconds inside;
OpenCV camera axes (+X right, +Y down, +Z forward); poses named
``T_target_source`` so that ``apply(T_world_camera, points_camera)`` reads
right; integer pixel coordinates are pixel centres.

Every class validates its arrays at construction and raises
:class:`~woundview.errors.InputError` saying what was expected and what came.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError
from .io import atomic_write_bytes

# measurements.json's model lives in woundview.results; the data model re-exports it (one definition, two homes)
from .results import MEASUREMENT_KEYS as MEASUREMENT_KEYS
from .results import MEASUREMENTS_CORE_KEYS as MEASUREMENTS_CORE_KEYS
from .results import MEASUREMENTS_REQUIRED_KEYS as MEASUREMENTS_REQUIRED_KEYS
from .results import MEASUREMENTS_SCHEMA as MEASUREMENTS_SCHEMA
from .results import QUALITY_STATUSES as QUALITY_STATUSES
from .results import STATUS_WORDS as STATUS_WORDS
from .results import Measurements as Measurements
from .results import MeasureQuality as MeasureQuality
from .results import Quality as Quality
from .results import QualityStatus as QualityStatus
from .results import worse_status as worse_status

__all__ = [
    "CameraIntrinsics",
    "RGBDFrame",
    "Capture",
    "Pose",
    "Mesh",
    "WoundLabels",
]  # and, re-exported, measurements.json's model (woundview.results)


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
