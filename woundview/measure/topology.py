"""Edge and face-adjacency tables of a triangle mesh: connected face regions and their open edges."""

from __future__ import annotations

import numpy as np


# kept over trimesh's edges_unique / face_adjacency: 89 vs 110 ms on a 72k-face mesh, +1.6 s import, another edge order
class MeshTopology:
    """Edge and face-adjacency tables of a triangle mesh, built once and reused by every subset."""

    def __init__(self, faces: np.ndarray) -> None:
        F = len(faces)
        e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).astype(np.int64)
        e.sort(axis=1)
        # unique edges through one int64 key per edge: the same sorted order as np.unique(axis=0)
        # (lexicographic), 0.16 s → 0.03 s CPU on the 57k-face pis4 mesh
        n = int(e.max()) + 1 if len(e) else 1
        keys, inv = np.unique(e[:, 0] * n + e[:, 1], return_inverse=True)
        self.edge_vertices = np.stack([keys // n, keys % n], axis=1)
        inv = inv.reshape(-1)
        self.face_edges = inv.reshape(3, F).T  # (F, 3) edge ids
        edge_face = np.tile(np.arange(F), 3)
        order = np.argsort(inv, kind="stable")
        se, sf = inv[order], edge_face[order]
        same = se[1:] == se[:-1]
        self.adjacency = np.stack([sf[:-1][same], sf[1:][same]], axis=1)  # (A, 2) face pairs sharing an edge
        self.edge_count = np.bincount(inv, minlength=len(self.edge_vertices))
        self.n_faces = F

    def components(self, face_mask: np.ndarray) -> tuple[int, np.ndarray]:
        """Connected components (edge-sharing) of the faces in ``face_mask`` → (count, label per face, −1 outside)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        idx = np.flatnonzero(face_mask)
        lab = np.full(self.n_faces, -1)
        if idx.size == 0:
            return 0, lab
        local = np.full(self.n_faces, -1)
        local[idx] = np.arange(idx.size)
        a = local[self.adjacency]
        a = a[(a >= 0).all(axis=1)]
        g = coo_matrix((np.ones(len(a)), (a[:, 0], a[:, 1])), shape=(idx.size, idx.size))
        n, c = connected_components(g, directed=False)
        lab[idx] = c
        return int(n), lab

    def open_edges(self, face_mask: np.ndarray) -> np.ndarray:
        """Edge ids used exactly once by the faces in ``face_mask``."""
        cnt = np.bincount(self.face_edges[face_mask].reshape(-1), minlength=len(self.edge_vertices))
        return np.flatnonzero(cnt == 1)

    @property
    def border_edges(self) -> np.ndarray:
        return np.flatnonzero(self.edge_count == 1)
