"""Mesh connectivity on the host (numpy): edges, vertex neighbours, boundary and watertightness."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["unique_edges", "vertex_adjacency", "boundary_edges", "is_edge_manifold_closed"]


def unique_edges(faces) -> np.ndarray:
    """Undirected edges (E, 2), each once with i < j, sorted lexicographically."""
    f = np.asarray(faces, np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = np.sort(e, axis=1)
    return np.unique(e, axis=0)


def vertex_adjacency(faces, num_vertices: int) -> sp.csr_matrix:
    """Symmetric 0/1 vertex adjacency matrix (V, V) as scipy CSR."""
    e = unique_edges(faces)
    data = np.ones(2 * len(e))
    rows = np.concatenate([e[:, 0], e[:, 1]])
    cols = np.concatenate([e[:, 1], e[:, 0]])
    return sp.csr_matrix((data, (rows, cols)), shape=(num_vertices, num_vertices))


def boundary_edges(faces) -> np.ndarray:
    """Edges used by exactly one face, (B, 2) with i < j."""
    f = np.asarray(faces, np.int64)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    return uniq[counts == 1]


def is_edge_manifold_closed(faces) -> bool:
    """True when every undirected edge is shared by exactly two faces with opposite orientation."""
    f = np.asarray(faces, np.int64)
    if f.size == 0:
        return False
    d = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    u, c = np.unique(np.sort(d, axis=1), axis=0, return_counts=True)
    if np.any(c != 2):
        return False
    # consistent orientation: every directed edge appears once
    _, cd = np.unique(d, axis=0, return_counts=True)
    return bool(np.all(cd == 1))
