"""The wound bed (the chosen region of wound faces, its small holes filled) and its outer boundary loop.

The bed: connected regions of wound faces (faces sharing an edge); the largest by area is the bed (or the
one asked for); the others are reported.  Holes in the bed (non-wound regions enclosed by it) smaller than
``hole_fill_fraction`` of its area are filled — they are label noise, not skin islands.

The boundary: the bed's open edges; the loop of the longest component is the outer boundary (an Eulerian
circuit where a pinch vertex joins two loops, so it is always one closed loop), smoothed by
:mod:`woundview.measure.curve`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..types import Mesh
from .config import MeasurementConfig
from .curve import Tck, closed_arclength, periodic_spline, smooth_boundary_curves, spline_eval, spline_length
from .topology import MeshTopology


@dataclass
class BedSelection:
    faces: np.ndarray  # bool (F,) — the chosen bed, holes filled
    area_m2: float
    others_m2: list[float]  # areas of the other wound regions, largest first
    rank: int  # 0 = the largest
    filled_holes: int
    open_holes: int  # holes left open (too large to be label noise)


def select_bed(
    mesh: Mesh,
    face_labels: np.ndarray,
    *,
    topology: MeshTopology | None = None,
    rank: int = 0,
    face: int | None = None,
    hole_fill_fraction: float = 0.05,
    face_areas: np.ndarray | None = None,
) -> BedSelection | None:
    """Choose the wound bed among the connected wound regions (None when there is no wound face).

    ``rank`` picks the n-th largest region; ``face`` (a face index) picks the region containing it.
    """
    topo = topology or MeshTopology(mesh.faces)
    areas = mesh.face_areas_m2() if face_areas is None else face_areas
    n, lab = topo.components(face_labels)
    if n == 0:
        return None
    comp_area = np.bincount(lab[lab >= 0], weights=areas[lab >= 0], minlength=n)
    order = np.argsort(-comp_area, kind="stable")
    if face is not None:
        if not 0 <= face < mesh.n_faces:
            raise InputError(f"bed face {face}: expected a face index in [0, {mesh.n_faces})")
        if lab[face] < 0:
            raise InputError(f"bed face {face}: that face is not labelled wound")
        chosen = int(lab[face])
    else:
        if not 0 <= rank < n:
            raise InputError(f"bed rank {rank}: there are {n} wound region(s)")
        chosen = int(order[rank])
    bed = lab == chosen
    bed_area = float(comp_area[chosen])
    # Holes: components of the complement that touch neither the mesh border nor another region's outside.
    border_faces = np.zeros(mesh.n_faces, bool)
    be = topo.border_edges
    if be.size:
        border_faces = np.isin(topo.face_edges, be).any(axis=1)
    nc, clab = topo.components(~bed)
    filled = open_holes = 0
    if nc > 1:
        touches = np.bincount(clab[border_faces & (clab >= 0)], minlength=nc) > 0
        carea = np.bincount(clab[clab >= 0], weights=areas[clab >= 0], minlength=nc)
        # the largest complement region is the outside even on a closed mesh
        outside = int(np.argmax(carea))
        for c in range(nc):
            if c == outside or touches[c]:
                continue
            if carea[c] <= hole_fill_fraction * bed_area:
                bed |= clab == c
                filled += 1
            else:
                open_holes += 1
    others = [float(comp_area[c]) for c in order if c != chosen]
    return BedSelection(
        bed, float(areas[bed].sum()), others, int(np.flatnonzero(order == chosen)[0]), filled, open_holes
    )


@dataclass
class Boundary:
    vertex_loop: np.ndarray  # vertex indices of the outer loop, in order (not repeated at the end)
    raw_m: np.ndarray  # (N, 3) the loop's vertex positions
    smoothed_m: np.ndarray  # (M, 3) resampled and Savitzky–Golay smoothed
    spline: Tck  # FITPACK tck of the periodic cubic spline, parameter = chord length of the smoothed points
    perimeter_m: float
    raw_length_m: float
    loops: int  # boundary loops of the bed (1 + holes left open)
    touches_mesh_border: bool
    window: int  # Savitzky–Golay window (samples)
    spacing_m: float
    polyorder: int = 2
    extent_spline: Tck | None = None  # the twiced curve's spline, for the clinical length and width

    def sample(self, n: int = 512, *, extent: bool = False) -> np.ndarray:
        """n points of the smoothed boundary's spline (``extent``: of the twiced curve's, see
        ``MeasurementConfig.extent_twicing``)."""
        tck = self.extent_spline if extent and self.extent_spline is not None else self.spline
        t, k = tck[0], tck[2]
        u = np.linspace(t[k], t[-k - 1], n, endpoint=False)
        return spline_eval(tck, u)


def _order_loop(edges: np.ndarray) -> np.ndarray:
    """Vertex order of one closed loop of edges (an Eulerian circuit when a vertex has degree > 2)."""
    verts, inv = np.unique(edges, return_inverse=True)
    inv = inv.reshape(-1, 2)
    deg = np.bincount(inv.reshape(-1), minlength=len(verts))
    if np.all(deg == 2):
        nbr = np.full((len(verts), 2), -1)
        fill = np.zeros(len(verts), int)
        for a, b in inv:
            nbr[a, fill[a]] = b
            fill[a] += 1
            nbr[b, fill[b]] = a
            fill[b] += 1
        order = [0]
        prev, cur = -1, 0
        for _ in range(len(verts) - 1):
            nxt = nbr[cur, 0] if nbr[cur, 0] != prev else nbr[cur, 1]
            prev, cur = cur, nxt
            order.append(cur)
        return verts[np.asarray(order)]
    import networkx as nx

    g = nx.MultiGraph()
    g.add_edges_from(map(tuple, inv))
    if not nx.is_eulerian(g):
        g = nx.eulerize(g)
    circuit = [u for u, _v in nx.eulerian_circuit(g, source=int(inv[0, 0]))]
    return verts[np.asarray(circuit)]


def boundary_loop(
    mesh: Mesh, bed_faces: np.ndarray, *, topology: MeshTopology | None = None
) -> tuple[np.ndarray, int, bool]:
    """The bed's outer boundary as ordered vertex indices → (loop, number of loops, touches the mesh border)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    topo = topology or MeshTopology(mesh.faces)
    eids = topo.open_edges(bed_faces)
    if eids.size < 3:
        raise InputError("wound bed: it has no open boundary (a closed surface)")
    ev = topo.edge_vertices[eids]
    verts, inv = np.unique(ev, return_inverse=True)
    inv = inv.reshape(-1, 2)
    g = coo_matrix((np.ones(len(inv)), (inv[:, 0], inv[:, 1])), shape=(len(verts), len(verts)))
    n, lab = connected_components(g, directed=False)
    elab = lab[inv[:, 0]]
    seg = np.linalg.norm(mesh.vertices_m[ev[:, 0]] - mesh.vertices_m[ev[:, 1]], axis=1)
    length = np.bincount(elab, weights=seg, minlength=n)
    outer = int(np.argmax(length))
    loop = _order_loop(ev[elab == outer])
    touches = bool(np.isin(eids[elab == outer], topo.border_edges).any())
    return loop, int(n), touches


def measure_boundary(
    mesh: Mesh,
    bed_faces: np.ndarray,
    *,
    topology: MeshTopology | None = None,
    config: MeasurementConfig = MeasurementConfig(),
    open_loops: int | None = None,
) -> Boundary:
    loop, n_loops, touches = boundary_loop(mesh, bed_faces, topology=topology)
    raw = mesh.vertices_m[loop]
    smoothed, spl, win, spacing, twiced = smooth_boundary_curves(raw, config)
    return Boundary(
        loop,
        raw,
        smoothed,
        spl,
        spline_length(spl),
        float(closed_arclength(raw)[-1]),
        n_loops,
        touches,
        win,
        spacing,
        config.smoothing_polyorder,
        spl if twiced is smoothed else periodic_spline(twiced),
    )
