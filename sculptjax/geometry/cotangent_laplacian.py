"""Cotangent Laplacian of a triangle mesh (Pinkall & Polthier 1993; libigl's ``cotmatrix``).

Notation: V vertices, F faces. For face f with corners (0, 1, 2), edge e of the face is the edge
*opposite* corner e, i.e. edges (1, 2), (2, 0), (0, 1) in that order (libigl's order).
``C[f, e] = ½ cot(angle at corner e)``. The Laplacian has ``L[i, j] = Σ_{faces} C`` over the
(one or two) faces sharing edge ij and ``L[i, i] = -Σ_j L[i, j]``: negative semi-definite, L·1 = 0,
the same sign convention as libigl.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from jaxtyping import Array, Float, Int

__all__ = ["EDGE_CORNERS", "cotangent_weights", "cotangent_weights_numpy", "cotangent_laplacian",
           "cotangent_laplacian_scipy", "laplacian_from_weights_scipy", "laplacian_apply"]

#: corner pairs (source, dest) of the edge opposite corner e = 0, 1, 2
EDGE_CORNERS = np.array([[1, 2], [2, 0], [0, 1]], dtype=np.int32)


def cotangent_weights(vertices: Float[Array, "V 3"], faces: Int[Array, "F 3"]) -> Float[Array, "F 3"]:
    """Half cotangent of each face's angle at corner e: ``C[f, e] = ½ cot θ_{f,e}``.

    Computed as ``½ (a·b) / |a×b|`` with a, b the edge vectors leaving corner e (differentiable;
    a degenerate face gives 0, as libigl's ``cotmatrix_entries`` does via its clamped area).
    """
    p = vertices[faces]  # F 3 3
    out = []
    for e in range(3):
        s, d = EDGE_CORNERS[e]
        a = p[:, s] - p[:, e]
        b = p[:, d] - p[:, e]
        cross = jnp.linalg.norm(jnp.cross(a, b), axis=-1)
        dot = jnp.sum(a * b, axis=-1)
        safe = jnp.where(cross > 0, cross, 1.0)
        out.append(jnp.where(cross > 0, 0.5 * dot / safe, 0.0))
    return jnp.stack(out, axis=-1)


def _laplacian_triplets(weights, faces, xp):
    """(rows, cols, values) of the Laplacian's entries, duplicates to be summed (``xp``: np or jnp)."""
    C = weights.reshape(-1)
    src = faces[:, EDGE_CORNERS[:, 0]].reshape(-1)
    dst = faces[:, EDGE_CORNERS[:, 1]].reshape(-1)
    rows = xp.concatenate([src, dst, src, dst])
    cols = xp.concatenate([dst, src, src, dst])
    return rows, cols, xp.concatenate([C, C, -C, -C])


def laplacian_apply(weights: Float[Array, "F 3"], faces: Int[Array, "F 3"],
                    x: Float[Array, "V D"]) -> Float[Array, "V D"]:
    """``L @ x`` for the cotangent Laplacian given by ``weights`` (from ``cotangent_weights``).

    Matrix-free (segment sums over half-edges), jit-able and differentiable in weights and x.
    """
    n = x.shape[0]
    src = faces[:, EDGE_CORNERS[:, 0]].reshape(-1)
    dst = faces[:, EDGE_CORNERS[:, 1]].reshape(-1)
    w = weights.reshape(-1)[:, None].astype(x.dtype)
    diff = w * (x[dst] - x[src])  # contribution to row src; the negative goes to row dst
    return jax.ops.segment_sum(diff, src, n) - jax.ops.segment_sum(diff, dst, n)


def cotangent_laplacian(vertices: Float[Array, "V 3"], faces: Int[Array, "F 3"]):
    """The cotangent Laplacian as a ``jax.experimental.sparse.BCOO`` (V, V) matrix (libigl signs)."""
    from jax.experimental import sparse as jsparse

    n = vertices.shape[0]
    rows, cols, vals = _laplacian_triplets(cotangent_weights(vertices, faces), faces, jnp)
    idx = jnp.stack([rows, cols], -1)
    return jsparse.BCOO((vals, idx), shape=(n, n))


def cotangent_laplacian_scipy(vertices, faces) -> sp.csr_matrix:
    """Host (numpy float64) cotangent Laplacian as a scipy CSR matrix, equal to ``igl.cotmatrix``."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    return laplacian_from_weights_scipy(cotangent_weights_numpy(v, f), f, v.shape[0])


def laplacian_from_weights_scipy(weights: np.ndarray, faces: np.ndarray, num_vertices: int) -> sp.csr_matrix:
    """The (V, V) scipy CSR Laplacian of half-cotangent ``weights`` (F, 3) on ``faces`` (F, 3)."""
    rows, cols, vals = _laplacian_triplets(np.asarray(weights), np.asarray(faces), np)
    return sp.coo_matrix((vals, (rows, cols)), shape=(num_vertices, num_vertices)).tocsr()


def cotangent_weights_numpy(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Host float64 ``cotangent_weights``: (F, 3) half cotangents of float64 vertices (V, 3), faces (F, 3)."""
    p = v[f]
    out = np.zeros(f.shape, np.float64)
    for e in range(3):
        s, d = EDGE_CORNERS[e]
        a = p[:, s] - p[:, e]
        b = p[:, d] - p[:, e]
        cross = np.linalg.norm(np.cross(a, b), axis=-1)
        dot = np.sum(a * b, axis=-1)
        out[:, e] = np.where(cross > 0, 0.5 * dot / np.where(cross > 0, cross, 1.0), 0.0)
    return out
