"""Mesh exports: PLY as stored (OpenCV camera axes, metres) and GLB in glTF's +Y-up axes (metres).

glTF fixes +Y up and the viewer looking down −Z; the OpenCV camera frame has
+Y down and +Z forward.  The GLB therefore holds ``diag(1, −1, −1) · p``: a
180° rotation about X (not a mirror, so triangle winding is kept).  Both files
state their frame: PLY in header comments, GLB in the scene's ``extras``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import __version__
from ..io import atomic_write_bytes
from ..types import Mesh
from .source import ExportRecord, ExportSource

OPENCV_TO_GLTF = np.diag([1.0, -1.0, -1.0])
FRAME_OPENCV = "reference camera, OpenCV axes (+X right, +Y down, +Z forward), metres"
FRAME_GLTF = (
    "reference camera in glTF axes (+X right, +Y up, +Z toward the viewer), metres; p_gltf = diag(1, -1, -1) p_opencv"
)


def _mesh_of(source: ExportSource, role: str) -> tuple[ExportRecord, Mesh]:
    from .source import ExportError

    for rec in reversed(source.records):  # the latest visit that has one
        if role in rec.files:
            return rec, Mesh.load_ply(rec.checked_file(role))
    raise ExportError(f"no {role}.ply in this source")


def ply_bytes(mesh: Mesh, comments: list[str]) -> bytes:
    """Binary little-endian PLY: float64 x y z, uchar RGB when present, int32 face indices."""
    has_c = mesh.vertex_colors is not None
    head = ["ply", "format binary_little_endian 1.0"]
    head += [f"comment {c}" for c in comments]
    head += [f"element vertex {mesh.n_vertices}", "property double x", "property double y", "property double z"]
    if has_c:
        head += ["property uchar red", "property uchar green", "property uchar blue"]
    head += [f"element face {mesh.n_faces}", "property list uchar int vertex_indices", "end_header"]
    vdt = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")] + ([("r", "u1"), ("g", "u1"), ("b", "u1")] if has_c else [])
    v = np.empty(mesh.n_vertices, dtype=vdt)
    v["x"], v["y"], v["z"] = mesh.vertices_m.T
    if has_c:
        v["r"], v["g"], v["b"] = mesh.vertex_colors.T
    f = np.empty(mesh.n_faces, dtype=[("n", "u1"), ("i", "<i4", (3,))])
    f["n"] = 3
    f["i"] = mesh.faces
    return ("\n".join(head) + "\n").encode("ascii") + v.tobytes() + f.tobytes()


def write_ply(source: ExportSource, out: Path, *, deidentify_: bool = False, role: str = "mesh") -> None:
    rec, mesh = _mesh_of(source, role)
    comments = [f"woundview {__version__} export", f"frame: {FRAME_OPENCV}", "units: metres"]
    sha = rec.provenance.get("capture_sha256")
    if sha:
        comments.append(f"capture_sha256: {sha}")
    atomic_write_bytes(out, ply_bytes(mesh, comments))


def glb_bytes(mesh: Mesh, extras: dict) -> bytes:
    import trimesh

    tm = mesh.transformed(
        np.block([[OPENCV_TO_GLTF, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]), frame="gltf"
    ).to_trimesh()
    scene = trimesh.Scene(tm)
    scene.metadata.update({"woundview": extras})
    return trimesh.exchange.gltf.export_glb(scene, include_normals=False)


def write_glb(source: ExportSource, out: Path, *, deidentify_: bool = False, role: str = "mesh") -> None:
    rec, mesh = _mesh_of(source, role)
    extras = {
        "frame": FRAME_GLTF,
        "units": "metres",
        "generator": f"woundview {__version__}",
        "source_frame": FRAME_OPENCV,
    }
    if rec.provenance.get("capture_sha256"):
        extras["capture_sha256"] = rec.provenance["capture_sha256"]
    atomic_write_bytes(out, glb_bytes(mesh, extras))


def read_glb_json(data: bytes) -> dict:
    """The JSON chunk of a GLB (for checks)."""
    import json
    import struct

    magic, _version, _length = struct.unpack_from("<4sII", data, 0)
    if magic != b"glTF":
        raise ValueError("not a GLB file")
    clen, ctype = struct.unpack_from("<I4s", data, 12)
    if ctype != b"JSON":
        raise ValueError("GLB: first chunk is not JSON")
    return json.loads(data[20 : 20 + clen])
