"""``antialias``: analytic silhouette antialiasing with gradients to vertex positions.

This is the antialiasing operation of nvdiffrast (Laine et al. 2020, Sec. 3.4):
for every horizontally or vertically adjacent pixel pair (P, Q) with different triangle ids,
take the foreground triangle T (the one of the two that is nearer, or the only one; its pixel is
P). If an edge of T crosses the segment P -> Q and that edge is a silhouette edge (no neighbour
across it, or a neighbour facing the other way), let t in (0, 1] be the crossing position along
the segment (edge functions are affine in screen space, so t = e(P) / (e(P) - e(Q))). Treating
pixels as unit boxes, the triangle covers Q's box by max(0, t - 1/2) and leaves P's box uncovered
by max(0, 1/2 - t), and colours are blended by these coverages:
    t >= 1/2:  c_Q += (t - 1/2) (c_P - c_Q)        t < 1/2:  c_P += (1/2 - t) (c_Q - c_P).
The crossing depends on the positions of the edge's two vertices, which carries gradients from
the image to ``pos_clip`` at silhouettes and occlusion boundaries, where plain rasterization has
none. Contributions of all pairs add up (as in nvdiffrast).

``antialias_topology(faces)`` is the precomputation (nvdiffrast's topology hash): for each
triangle and edge, the triangle across it, -1 on a boundary or non-manifold edge.
"""

from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from sculptjax.errors import InputError
from sculptjax.raster.clip import HOMOGENEOUS_LIMIT, pixel_ndc
from sculptjax.raster.rasterize import Fragments

__all__ = ["antialias", "antialias_topology", "antialias_view"]


def antialias_topology(faces) -> Int[Array, "F 3"]:
    """(F, 3) int32: the face across the edge opposite corner i of each face, -1 if none.

    Computed on the host with numpy (sort of the 3F undirected edges). Edges shared by more than
    two faces are treated as boundaries (always silhouettes).
    """
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3:
        raise InputError(f"faces must have shape (F, 3), got {f.shape}")
    f = f.astype(np.int64)
    n = f.shape[0]
    a = np.stack([f[:, 1], f[:, 2], f[:, 0]], 1).reshape(-1)
    b = np.stack([f[:, 2], f[:, 0], f[:, 1]], 1).reshape(-1)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo * (int(f.max(initial=0)) + 1) + hi
    order = np.argsort(key, kind="stable")
    ks = key[order]
    opp = np.full(3 * n, -1, np.int64)
    if ks.size:
        start = np.concatenate([[True], ks[1:] != ks[:-1]])
        run_id = np.cumsum(start) - 1
        run_len = np.bincount(run_id)
        first = np.nonzero(start)[0]
        pair = first[run_len == 2]
        e0, e1 = order[pair], order[pair + 1]
        opp[e0] = e1 // 3
        opp[e1] = e0 // 3
    return jnp.asarray(opp.reshape(n, 3).astype(np.int32))


def _silhouette_edges(pos: Float[Array, "V 4"], faces: Int[Array, "F 3"], topo: Int[Array, "F 3"]) -> Bool[Array, "F 3"]:
    """Whether the edge opposite corner i of each face is a silhouette edge: no face across it, or
    one facing the other way (facing: the sign of the clip-space orientation determinant, > 0
    front-facing). Per face once, not per pixel pair."""
    c = pos[faces.T]
    x, y, w = c[..., 0], c[..., 1], c[..., 3]
    det = x[0] * (y[1] * w[2] - w[1] * y[2]) + y[0] * (w[1] * x[2] - x[1] * w[2]) + w[0] * (x[1] * y[2] - y[1] * x[2])
    front = det > 0
    return (topo < 0) | (front[jnp.maximum(topo, 0)] != front[:, None])


def _edge_values(x: Float[Array, "3 N"], y: Float[Array, "3 N"], w: Float[Array, "3 N"],
                 X: Float[Array, "K N"], Y: Float[Array, "K N"]
                 ) -> tuple[Float[Array, "3 K N"], Float[Array, "3 N"], Float[Array, "3 N"]]:
    """Edge functions q_i (i = 0..2, edge opposite corner i) of N triangles with clip corners
    (x, y, w) at K NDC points (X, Y) each, up to a per-edge scale, and their NDC gradients
    (dq_i/dX, dq_i/dY) (normals of the edges in screen space). The per-triangle terms are computed
    once for all K points; corners and points lie on leading axes, pairs on the last.

    Sign convention: on the triangle all q_i share the sign of sum_i q_i. Within one edge the
    scale does not depend on the point, so ratios q_i(P) / q_i(Q) are exact.
    """
    ws = jnp.where(w > 0, w, 1.0)
    PX, PY = x / ws, y / ws
    ok = jnp.all((w > 0) & (jnp.abs(PX) <= HOMOGENEOUS_LIMIT) & (jnp.abs(PY) <= HOMOGENEOUS_LIMIT), 0)
    # the edge opposite corner i runs from corner a = i + 1 to corner b = i + 2
    v = jnp.stack([x, y, w, PX, PY], 1)[:, :, None]
    xa, ya, wa, PXa, PYa = jnp.unstack(jnp.roll(v, -1, 0), axis=1)
    xb, yb, wb, PXb, PYb = jnp.unstack(jnp.roll(v, -2, 0), axis=1)
    q2 = (PXa - X) * (PYb - Y) - (PXb - X) * (PYa - Y)
    hx, hy, hc = ya * wb - wa * yb, wa * xb - xa * wb, xa * yb - ya * xb
    q = jnp.where(ok, q2, hx * X + hy * Y + hc)
    gx = jnp.where(ok, PYa - PYb, hx)[:, 0]
    gy = jnp.where(ok, PXb - PXa, hy)[:, 0]
    return q, gx, gy


def _pairs(color, tri, zw, pos, faces, topo, XA, YA, XB, YB, horizontal, height: int, width: int):
    """Colour deltas (for the A and B pixel of each pair) of a list of adjacent pixel pairs.

    horizontal: per pair, whether B is right of A (else below it). As in nvdiffrast, an edge is
    handled by the horizontal pairs when it is more vertical than horizontal on screen (in
    pixels) and by the vertical pairs otherwise, so that each edge contributes its coverage once.
    """
    ta, tb = tri[0], tri[1]
    za, zb = zw[0], zw[1]
    ca, cb = color[0], color[1]
    a_front = (ta >= 0) & ((tb < 0) | (za <= zb))
    ft = jnp.where(a_front, ta, tb)
    active = (ta != tb) & (ft >= 0)
    # per pair, the front triangle's corner ids and which of its edges are silhouettes: one gather
    rows = jnp.concatenate([faces, _silhouette_edges(pos, faces, topo).astype(jnp.int32)], 1)[jnp.maximum(ft, 0)].T
    sil_edge = rows[3:] > 0
    c = pos[rows[:3]]
    # the front pixel P and the other Q, on a leading axis of 2
    X = jnp.where(a_front, jnp.stack([XA, XB]), jnp.stack([XB, XA]))
    Y = jnp.where(a_front, jnp.stack([YA, YB]), jnp.stack([YB, YA]))
    q, gx, gy = _edge_values(c[..., 0], c[..., 1], c[..., 3], X, Y)
    qp, qq = q[:, 0], q[:, 1]
    s = jax.lax.stop_gradient(jnp.where(jnp.sum(qp, 0) >= 0, 1.0, -1.0))
    # the crossing t = e(P) / (e(P) - e(Q)) of each edge whose sign flips from P to Q
    cross = jax.lax.stop_gradient((qq * s < 0) & (qp * s >= 0))
    ts = jnp.where(cross, qp / jnp.where(cross, qp - qq, 1.0), 2.0)
    edge = jnp.argmin(jax.lax.stop_gradient(ts), axis=0)
    first = edge == jnp.arange(3)[:, None]
    t = jnp.sum(jnp.where(first, ts, 0.0), 0)
    gxs = jax.lax.stop_gradient(jnp.sum(jnp.where(first, gx, 0.0), 0))
    gys = jax.lax.stop_gradient(jnp.sum(jnp.where(first, gy, 0.0), 0))
    # Normal in pixel units: dq/dj = dq/dX * 2/W, dq/di = -dq/dY * 2/H.
    nxp, nyp = jnp.abs(gxs) * (2.0 / width), jnp.abs(gys) * (2.0 / height)
    mine = jnp.where(horizontal, nxp >= nyp, nxp < nyp)
    sil = jnp.any(first & sil_edge, 0)
    ok = active & sil & mine & (t <= 1.0)
    # t >= 1/2: Q's box gets t - 1/2 of P's colour; else P's box 1/2 - t of Q's
    into_q = t >= 0.5
    cover = jnp.where(ok, jnp.where(into_q, t - 0.5, 0.5 - t), 0.0)
    into_a = a_front != into_q
    d = cb - ca
    d_a = jnp.where(into_a, cover, 0.0)[:, None] * d
    d_b = jnp.where(into_a, 0.0, cover)[:, None] * -d
    return d_a, d_b


def antialias_view(color: Float[Array, "H W C"], tri: Int[Array, "H W"], zw: Float[Array, "H W"],
                   pos: Float[Array, "V 4"], faces: Int[Array, "F 3"], topo: Int[Array, "F 3"]) -> Float[Array, "H W C"]:
    """``antialias`` of one view from its triangle ids and z/w (``Fragments`` fields) and topology."""
    h, w = tri.shape
    i, j = jnp.meshgrid(jnp.arange(h, dtype=jnp.int32), jnp.arange(w, dtype=jnp.int32), indexing="ij")
    X, Y = pixel_ndc(i, j, h, w)
    # Horizontal pairs (i, j) - (i, j + 1), then vertical pairs (i, j) - (i + 1, j), flattened
    # into one list of pairs: one ``_pairs`` for both directions (two calls compiled the whole
    # per-pair computation, and its gradient, twice).
    L, R = (slice(None), slice(None, -1)), (slice(None), slice(1, None))
    U, D = (slice(None, -1), slice(None)), (slice(1, None), slice(None))
    n_h = h * (w - 1)
    both = lambda a, first, second: jnp.concatenate([a[first].reshape((-1,) + a.shape[2:]),
                                                     a[second].reshape((-1,) + a.shape[2:])], 0)
    A = lambda a: both(a, L, U)
    B = lambda a: both(a, R, D)
    horizontal = jnp.arange(n_h + (h - 1) * w) < n_h
    da, db = _pairs((A(color), B(color)), (A(tri), B(tri)), (A(zw), B(zw)), pos, faces, topo,
                    A(X), A(Y), B(X), B(Y), horizontal, h, w)
    c = color.shape[-1]
    out = color
    out = out + jnp.pad(da[:n_h].reshape(h, w - 1, c), ((0, 0), (0, 1), (0, 0)))
    out = out + jnp.pad(db[:n_h].reshape(h, w - 1, c), ((0, 0), (1, 0), (0, 0)))
    out = out + jnp.pad(da[n_h:].reshape(h - 1, w, c), ((0, 1), (0, 0), (0, 0)))
    out = out + jnp.pad(db[n_h:].reshape(h - 1, w, c), ((1, 0), (0, 0), (0, 0)))
    return out


def antialias(color: Float[Array, "*B H W C"], frags: Fragments, pos_clip: Float[Array, "*B V 4"],
              faces: Int[Array, "F 3"], *, topology: Optional[Int[Array, "F 3"]] = None
              ) -> Float[Array, "*B H W C"]:
    """Antialias silhouette and occlusion edges of ``color`` (nvdiffrast's ``antialias``).

    Args:
        color: (H, W, C) or (B, H, W, C) image rendered from ``frags`` (e.g. shaded, composited
            over a background).
        frags: the ``rasterize`` output for the same pos_clip/faces.
        pos_clip: (V, 4) or (B, V, 4) clip positions (gradients flow to them).
        faces: (F, 3) int32.
        topology: ``antialias_topology(faces)``; computed on the host when None (faces must then
            be concrete).

    Returns:
        The antialiased image, same shape as ``color``.
    """
    color = jnp.asarray(color)
    batched = frags.tri_id.ndim == 3
    if color.ndim != frags.tri_id.ndim + 1 or color.shape[:-1] != frags.tri_id.shape:
        raise InputError(f"color must have shape {frags.tri_id.shape + ('C',)}, got {color.shape}")
    pos_clip = jnp.asarray(pos_clip)
    if pos_clip.ndim != (3 if batched else 2) or pos_clip.shape[-1] != 4:
        raise InputError(f"pos_clip must match the fragments' batch, got shape {pos_clip.shape}")
    if topology is None:
        if isinstance(faces, jax.core.Tracer):
            raise InputError("antialias under jit with traced faces needs topology=antialias_topology(faces)")
        topology = antialias_topology(faces)
    faces = jnp.asarray(faces, jnp.int32)
    if batched:
        return jax.vmap(antialias_view, in_axes=(0, 0, 0, 0, None, None))(
            color, frags.tri_id, frags.zw, pos_clip, faces, topology)
    return antialias_view(color, frags.tri_id, frags.zw, pos_clip, faces, topology)
