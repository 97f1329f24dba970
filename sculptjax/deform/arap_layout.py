"""ARAP data as a differentiable function of a traced rest shape (for edits whose rest shape
depends on earlier edit numbers, e.g. a drag after a pose).

``arap_precompute`` builds everything on the host from concrete vertices. Here the work is split:
``arap_layout`` (host, once per mesh connectivity and handle set) computes what depends on the
connectivity alone — the reordering, the sparsity pattern of -L_ff and of L_fb, and for every
half-edge entry of the Laplacian its slot in those patterns — and ``arap_data_at(layout, rest)``
(JAX, traced) fills in the values: cotangent weights C of ``rest``, the CSR values of -L_ff and
L_fb (segment sums of ±C into their slots) and the rest edge vectors. The result is an
``ArapData`` that ``arap_solve`` takes as it is; its host factorisation is found in (or added to)
the content-addressed memo by the matrix values, so a new rest shape costs one factorisation and
a known one none. Gradients with respect to ``rest`` flow through C, the edge vectors and L_fb
into optimistix's implicit adjoint, and through ``custom_linear_solve``'s matrix-vector product.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from sculptjax.core.arrays import device_array
from sculptjax.core.mesh import validate_faces
from sculptjax.deform.arap import ArapData, check_handles
from sculptjax.geometry.cotangent_laplacian import EDGE_CORNERS, cotangent_weights

__all__ = ["ArapLayout", "arap_layout", "arap_data_at"]


class ArapLayout(NamedTuple):
    """Connectivity-only ARAP tables (from ``arap_layout``); no vertex positions.

    Fields: faces (F, 3); handle_ids (B,); free_ids (N,); A_indices / A_indptr: CSR pattern of
    -L_ff; a_slots (K_a,) and a_terms (K_a,): which entry of the Laplacian triplet list goes to
    which CSR slot; lfb_rows / lfb_cols (K,) pattern of L_fb, lfb_slots / lfb_terms likewise;
    inv_order, faces_p, inc: the struct-of-arrays tables of ``ArapData``.
    """

    faces: Int[Array, "F 3"]
    handle_ids: Int[Array, "B"]
    free_ids: Int[Array, "N"]
    A_indices: Int[Array, "nnz"]
    A_indptr: Int[Array, "N1"]
    a_slots: Int[Array, "Ka"]
    a_terms: Int[Array, "Ka"]
    lfb_rows: Int[Array, "K"]
    lfb_cols: Int[Array, "K"]
    lfb_slots: Int[Array, "Kb"]
    lfb_terms: Int[Array, "Kb"]
    inv_order: Int[Array, "V"]
    faces_p: Int[Array, "F 3"]
    inc: Int[Array, "V D"]


def _triplets(f: np.ndarray):
    """Rows, columns and signs of the Laplacian's half-edge entries (4 per half-edge): the entry
    t carries sign[t] * C.reshape(-1)[t % 3F], as ``geometry``'s triplet list."""
    src = f[:, EDGE_CORNERS[:, 0]].reshape(-1)
    dst = f[:, EDGE_CORNERS[:, 1]].reshape(-1)
    rows = np.concatenate([src, dst, src, dst])
    cols = np.concatenate([dst, src, src, dst])
    sign = np.repeat([1.0, 1.0, -1.0, -1.0], src.size)
    return rows, cols, sign


def _pattern(r: np.ndarray, c: np.ndarray, ncols: int):
    """Sorted unique (row, col) keys and each entry's slot among them."""
    keys = r.astype(np.int64) * ncols + c
    uniq, slot = np.unique(keys, return_inverse=True)
    return uniq, slot


def arap_layout(num_vertices: int, faces, handle_ids) -> ArapLayout:
    """Host tables of ARAP on ``faces`` with these handles, for any rest positions (V = ``num_vertices``)."""
    nv = int(num_vertices)
    f = validate_faces(faces, nv).astype(np.int64)
    h = check_handles(handle_ids, nv).astype(np.int64)
    is_free = np.ones(nv, bool)
    is_free[h] = False
    free = np.nonzero(is_free)[0]
    pos_free = np.full(nv, -1, np.int64)
    pos_free[free] = np.arange(free.size)
    pos_h = np.full(nv, -1, np.int64)
    pos_h[h] = np.arange(h.size)
    rows, cols, _ = _triplets(f)
    term = np.arange(rows.size)
    ff = is_free[rows] & is_free[cols]
    keys_a, slot_a = _pattern(pos_free[rows[ff]], pos_free[cols[ff]], free.size)
    a_rows = keys_a // free.size
    indptr = np.concatenate([[0], np.cumsum(np.bincount(a_rows, minlength=free.size))])
    fb = is_free[rows] & ~is_free[cols]
    keys_b, slot_b = _pattern(pos_free[rows[fb]], pos_h[cols[fb]], h.size)
    order = np.concatenate([free, h])
    inv_order = np.empty(nv, np.int64)
    inv_order[order] = np.arange(nv)
    fp = inv_order[f]
    corner_v = fp.reshape(-1)
    deg = np.bincount(corner_v, minlength=nv)
    srt = np.argsort(corner_v, kind="stable")
    slot = np.arange(corner_v.size) - np.repeat(np.concatenate([[0], np.cumsum(deg)[:-1]]), deg)
    inc = np.full((nv, max(int(deg.max()), 1)), corner_v.size, np.int64)
    inc[corner_v[srt], slot] = srt
    i32 = lambda a: device_array(a, jnp.int32)  # noqa: E731 (compiles nothing)
    return ArapLayout(i32(f), i32(h), i32(free), i32(keys_a % free.size), i32(indptr), i32(slot_a),
                      i32(term[ff]), i32(keys_b // h.size), i32(keys_b % h.size), i32(slot_b), i32(term[fb]),
                      i32(inv_order), i32(fp), i32(inc))


def arap_data_at(layout: ArapLayout, rest: Float[Array, "V 3"]) -> ArapData:
    """``ArapData`` for rest positions ``rest`` (traced is fine), equal to ``arap_precompute``'s
    up to rounding (C is computed in ``rest``'s dtype rather than float64)."""
    f = layout.faces
    cot = cotangent_weights(rest, f)
    c = cot.reshape(-1)
    vals = jnp.concatenate([c, c, -c, -c])  # the triplet list's values
    nnz = layout.A_indices.shape[0]
    a_data = -jax.ops.segment_sum(vals[layout.a_terms], layout.a_slots, nnz)
    lfb_vals = jax.ops.segment_sum(vals[layout.lfb_terms], layout.lfb_slots, layout.lfb_rows.shape[0])
    p = rest[f]
    er = jnp.stack([(p[:, int(EDGE_CORNERS[e, 0])] - p[:, int(EDGE_CORNERS[e, 1])]).T for e in range(3)])
    return ArapData(rest, f, cot, layout.handle_ids, layout.free_ids, a_data, layout.A_indices,
                    layout.A_indptr, layout.inv_order, layout.faces_p, er, layout.inc, layout.lfb_rows,
                    layout.lfb_cols, lfb_vals)
