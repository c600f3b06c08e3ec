"""The meshes sent to browsers: the wound bed tinted, faces turned to the reference camera, decimated to what a
tablet's WebGL draws smoothly (a coarse mesh at once, a finer one after), made once per version for both
servers.  Nothing here imports viser (:mod:`woundview.ui.app` draws them)."""

from __future__ import annotations

import logging
import math
import threading

import numpy as np

from .controller import ResultView

log = logging.getLogger(__name__)


WOUND_TINT = np.array([230, 70, 60], np.float32)


def tinted_vertex_colors(rv: ResultView) -> np.ndarray:
    mesh = rv.mesh
    base = (
        mesh.vertex_colors.astype(np.float32)
        if mesh.vertex_colors is not None
        else np.full((mesh.n_vertices, 3), 200, np.float32)
    )
    if rv.face_labels is not None and rv.face_labels.any():
        wound_v = np.zeros(mesh.n_vertices, bool)
        wound_v[mesh.faces[rv.face_labels].reshape(-1)] = True
        base[wound_v] = base[wound_v] * 0.45 + WOUND_TINT * 0.55
    return base.clip(0, 255).astype(np.uint8)


#: faces sent to browsers: a tablet's (or a CI runner's software) WebGL draws this many smoothly; the server
#: keeps the full mesh for measuring and for resolving taps
BROWSER_MAX_FACES = 40_000


def browser_mesh(rv: ResultView, max_faces: int = BROWSER_MAX_FACES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices (N, 3) float32, faces (M, 3) facing the reference camera, RGB uint8 colours) for the browser.

    The wound bed is tinted on the full mesh first; a larger mesh is then
    reduced by quadric decimation (Open3D), which carries the vertex colours,
    so the tinted bed survives.  The boundary is drawn as its own curve.
    """
    mesh = rv.mesh
    colors = tinted_vertex_colors(rv)
    if mesh.n_faces > max_faces:
        from .._o3d import open3d

        o3d = open3d()
        tm = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(mesh.vertices_m.astype(np.float64)),
            o3d.utility.Vector3iVector(mesh.faces.astype(np.int32)),
        )
        tm.vertex_colors = o3d.utility.Vector3dVector(colors.astype(np.float64) / 255.0)
        tm = tm.simplify_quadric_decimation(int(max_faces))
        tm.remove_unreferenced_vertices()
        from ..types import Mesh

        small = Mesh(
            np.asarray(tm.vertices),
            np.asarray(tm.triangles, np.int64),
            (np.asarray(tm.vertex_colors) * 255.0).round().clip(0, 255).astype(np.uint8),
            mesh.frame,
        )
        log.info("mesh for browsers: %d → %d faces", mesh.n_faces, small.n_faces)
        mesh, colors = small, small.vertex_colors
    return mesh.vertices_m.astype(np.float32), facing_camera(mesh), colors


#: faces of the first, coarse mesh sent while the finer one is made (vertex clustering: 0.2 s for a 360k-face
#: pis4 mesh on the loaded 2-core machine; 0.6 s to 40k faces, against 9.9 s for the quadric decimation to 40k)
COARSE_FACES = 20_000


def coarse_browser_mesh(rv: ResultView, faces: int = COARSE_FACES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Like :func:`browser_mesh`, fast and coarse: vertex clustering on a grid whose cell gives about ``faces``
    faces over the mesh's area (the tinted bed's colours are averaged per cell)."""
    from .._o3d import open3d
    from ..types import Mesh

    o3d = open3d()
    mesh = rv.mesh
    colors = tinted_vertex_colors(rv)
    tm = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(mesh.vertices_m.astype(np.float64)),
        o3d.utility.Vector3iVector(mesh.faces.astype(np.int32)),
    )
    tm.vertex_colors = o3d.utility.Vector3dVector(colors.astype(np.float64) / 255.0)
    area = float(mesh.face_areas_m2().sum())
    cell = math.sqrt(2.0 * area / max(faces, 1))  # a grid cell holds about two triangles of the result
    small = tm.simplify_vertex_clustering(voxel_size=cell)
    out = Mesh(
        np.asarray(small.vertices),
        np.asarray(small.triangles, np.int64),
        (np.asarray(small.vertex_colors) * 255.0).round().clip(0, 255).astype(np.uint8),
        mesh.frame,
    )
    log.info("coarse mesh for browsers: %d → %d faces (%.1f mm cells)", mesh.n_faces, out.n_faces, cell * 1e3)
    return out.vertices_m.astype(np.float32), facing_camera(out), out.vertex_colors


def trimesh_of(verts: np.ndarray, faces: np.ndarray, colors: np.ndarray):
    import trimesh

    return trimesh.Trimesh(
        verts, faces, process=False, vertex_colors=np.concatenate([colors, np.full((len(verts), 1), 255, np.uint8)], 1)
    )


def label_anchor(axis_m: np.ndarray) -> np.ndarray:
    """Where a length or width label goes: the axis end to the left (smaller camera x; for a vertical axis the
    upper end, smaller y), so its text, which runs rightwards from there, lies over the wound and stays whole
    (issue 14: at the right-hand end in portrait the width label read ".7 mm")."""
    a = np.asarray(axis_m, float).reshape(2, 3)
    d = a[1] - a[0]
    if abs(d[0]) >= abs(d[1]):
        return a[int(np.argmin(a[:, 0]))]
    return a[int(np.argmin(a[:, 1]))]


#: guards the meshes made once per version and shared by both servers (:func:`shown_mesh`, :func:`fine_mesh`)
_LOCK = threading.Lock()


def facing_camera(mesh) -> np.ndarray:
    """Faces wound so that each faces the reference camera at the origin (viser draws front faces only)."""
    tri = mesh.vertices_m[mesh.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    away = np.einsum("ij,ij->i", n, tri.mean(axis=1)) > 0
    faces = mesh.faces.copy()
    faces[away] = faces[away][:, ::-1]
    return faces


def shown_mesh(cur) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The decimated mesh of a version, made once and shared by the operator's and the viewer's server."""
    with _LOCK:
        cached = getattr(cur, "_browser_mesh", None)
        if cached is None:
            if cur.view.mesh.n_faces > BROWSER_MAX_FACES:
                cached = coarse_browser_mesh(cur.view)
            else:  # small enough as it is: no finer mesh follows
                cached = browser_mesh(cur.view)
                cur._browser_mesh_fine = True
            cur._browser_mesh = cached
    return cached


def fine_mesh(cur) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The finer decimated mesh of a version (None when the coarse one is already the whole mesh)."""
    with _LOCK:
        if getattr(cur, "_browser_mesh_fine", None) is True:
            return None
        fine = getattr(cur, "_browser_mesh_fine", None)
        if fine is None:
            # vertex clustering again, on a finer grid: 0.6 s where quadric decimation took 9.9 s, and its
            # per-cell colour average draws an ArUco sticker as a grey-patterned square — the quadric's
            # large flat triangles drew it as black shards that read as a deep pit beside the wound (issue 14)
            fine = coarse_browser_mesh(cur.view, BROWSER_MAX_FACES)
            cur._browser_mesh_fine = fine
    return fine
