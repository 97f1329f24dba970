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
from jaxtyping import Array, Float, Int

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


def _edge_values(x, y, w, X, Y):
    """Edge functions q_i (i = 0..2, edge opposite corner i) at NDC points, up to a per-edge scale,
    and their NDC gradients (dq_i/dX, dq_i/dY) (normals of the edges in screen space).

    Sign convention: on the triangle all q_i share the sign of sum_i q_i. Within one edge the
    scale does not depend on the point, so ratios q_i(P) / q_i(Q) are exact.
    """
    ws = [jnp.where(w[k] > 0, w[k], 1.0) for k in range(3)]
    PX = [x[k] / ws[k] for k in range(3)]
    PY = [y[k] / ws[k] for k in range(3)]
    ok = (w[0] > 0) & (w[1] > 0) & (w[2] > 0)
    for k in range(3):
        ok = ok & (jnp.abs(PX[k]) <= HOMOGENEOUS_LIMIT) & (jnp.abs(PY[k]) <= HOMOGENEOUS_LIMIT)
    nx, nn = (1, 2, 0), (2, 0, 1)
    q, gx, gy = [], [], []
    for i in range(3):
        a, b = nx[i], nn[i]
        q2 = (PX[a] - X) * (PY[b] - Y) - (PX[b] - X) * (PY[a] - Y)
        hx, hy, hc = y[a] * w[b] - w[a] * y[b], w[a] * x[b] - x[a] * w[b], x[a] * y[b] - y[a] * x[b]
        q.append(jnp.where(ok, q2, hx * X + hy * Y + hc))
        gx.append(jnp.where(ok, PY[a] - PY[b], hx))
        gy.append(jnp.where(ok, PX[b] - PX[a], hy))
    return q, gx, gy


def _facing(pos, faces, t):
    """Sign of the clip-space orientation determinant of triangles t (> 0: front-facing)."""
    c = [pos[faces[t, k]] for k in range(3)]
    x = [ck[..., 0] for ck in c]
    y = [ck[..., 1] for ck in c]
    w = [ck[..., 3] for ck in c]
    det = (x[0] * (y[1] * w[2] - w[1] * y[2]) + y[0] * (w[1] * x[2] - x[1] * w[2])
           + w[0] * (x[1] * y[2] - y[1] * x[2]))
    return det > 0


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
    ft0 = jnp.maximum(ft, 0)
    PX, PY = jnp.where(a_front, XA, XB), jnp.where(a_front, YA, YB)
    QX, QY = jnp.where(a_front, XB, XA), jnp.where(a_front, YB, YA)
    c = [pos[faces[ft0, k]] for k in range(3)]
    x = [ck[..., 0] for ck in c]
    y = [ck[..., 1] for ck in c]
    w = [ck[..., 3] for ck in c]
    qp, gx, gy = _edge_values(x, y, w, PX, PY)
    qq, _, _ = _edge_values(x, y, w, QX, QY)
    s = jnp.where(qp[0] + qp[1] + qp[2] >= 0, 1.0, -1.0)
    big = 2.0
    ts = []
    for i in range(3):
        npi, nqi = qp[i] * s, qq[i] * s
        cross = (nqi < 0) & (npi >= 0)
        den = jnp.where(cross, npi - nqi, 1.0)
        ts.append(jnp.where(cross, npi / den, big))
    tstack = jnp.stack(ts, -1)
    edge = jnp.argmin(jax.lax.stop_gradient(tstack), axis=-1)
    t = jnp.take_along_axis(tstack, edge[..., None], -1)[..., 0]
    gxs = jnp.take_along_axis(jax.lax.stop_gradient(jnp.stack(gx, -1)), edge[..., None], -1)[..., 0]
    gys = jnp.take_along_axis(jax.lax.stop_gradient(jnp.stack(gy, -1)), edge[..., None], -1)[..., 0]
    # Normal in pixel units: dq/dj = dq/dX * 2/W, dq/di = -dq/dY * 2/H.
    nxp, nyp = jnp.abs(gxs) * (2.0 / width), jnp.abs(gys) * (2.0 / height)
    mine = jnp.where(horizontal, nxp >= nyp, nxp < nyp)
    opp = topo[ft0, edge]
    sil = (opp < 0) | (_facing(pos, faces, jnp.maximum(opp, 0)) != _facing(pos, faces, ft0))
    ok = active & sil & mine & (t <= 1.0)
    cf = jnp.where(a_front[..., None], ca, cb)
    cg = jnp.where(a_front[..., None], cb, ca)
    wg = jnp.where(ok & (t >= 0.5), t - 0.5, 0.0)[..., None]
    wf = jnp.where(ok & (t < 0.5), 0.5 - t, 0.0)[..., None]
    d_g = wg * (cf - cg)
    d_f = wf * (cg - cf)
    d_a = jnp.where(a_front[..., None], d_f, d_g)
    d_b = jnp.where(a_front[..., None], d_g, d_f)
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
