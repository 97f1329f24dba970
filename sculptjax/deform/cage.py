"""Cage-based deformation with mean value coordinates for closed triangle cages (Ju, Schaefer &
Warren 2005, "Mean value coordinates for closed triangular meshes", Fig. 4 pseudocode).

Notation: P points x, C cage vertices p_i, T cage triangles. For each point, u_i = (p_i - x)/d_i
on the unit sphere; each triangle contributes w_i = (θ_i - c_{i+1} θ_{i-1} - c_{i-1} θ_{i+1}) /
(d_i sin θ_{i+1} s_{i-1}) with θ_i the arc lengths of its spherical triangle. Normalised weights
λ (P, C) reproduce linear functions exactly (linear precision): Σ_i λ_i p_i = x, so the unmoved
cage gives back the rest shape; moving the cage to p'_i gives x' = Σ_i λ_i p'_i.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

__all__ = ["mean_value_coordinates", "cage_deform"]


def _mvc_point(x, cage, tris, eps):
    d_all = jnp.linalg.norm(cage - x, axis=-1)  # C
    u_all = (cage - x) / jnp.maximum(d_all, eps)[:, None]
    u = u_all[tris]  # T 3 3
    d = d_all[tris]  # T 3
    nxt = lambda a: jnp.roll(a, -1, axis=1)
    prv = lambda a: jnp.roll(a, 1, axis=1)
    l = jnp.linalg.norm(nxt(u) - prv(u), axis=-1)  # opposite corner i: |u_{i+1} - u_{i-1}|
    theta = 2.0 * jnp.arcsin(jnp.clip(l / 2.0, 0.0, 1.0))
    h = theta.sum(1) / 2.0  # T
    on_tri = jnp.pi - h < eps
    # point on a triangle's plane inside it: barycentric weights sin θ_i d_{i-1} d_{i+1}
    w_plane = jnp.sin(theta) * prv(d) * nxt(d)
    sin_t = jnp.sin(theta)
    c = (2.0 * jnp.sin(h)[:, None] * jnp.sin(h[:, None] - theta)) / jnp.maximum(nxt(sin_t) * prv(sin_t), eps) - 1.0
    det = jnp.linalg.det(u)
    s = jnp.sign(det)[:, None] * jnp.sqrt(jnp.maximum(1.0 - c * c, 0.0))
    skip = jnp.any(jnp.abs(s) <= eps, axis=1)  # x on the plane of the triangle but outside it
    w = (theta - nxt(c) * prv(theta) - prv(c) * nxt(theta)) / (d * nxt(sin_t) * prv(s))
    w = jnp.where(skip[:, None], 0.0, w)
    w = jnp.where(jnp.isfinite(w), w, 0.0)
    n = cage.shape[0]
    acc = jax.ops.segment_sum(w.reshape(-1), tris.reshape(-1), n)
    acc_plane = jax.ops.segment_sum(jnp.where(on_tri[:, None], w_plane, 0.0).reshape(-1), tris.reshape(-1), n)
    use_plane = jnp.any(on_tri)
    acc = jnp.where(use_plane, acc_plane, acc)
    # a point on a cage vertex gets that vertex alone
    at_vertex = d_all < eps
    acc = jnp.where(jnp.any(at_vertex), at_vertex.astype(acc.dtype), acc)
    return acc / jnp.sum(acc)


@jax.jit
def mean_value_coordinates(points: Float[Array, "P 3"], cage_vertices: Float[Array, "C 3"],
                           cage_faces: Int[Array, "T 3"]) -> Float[Array, "P C"]:
    """Mean value coordinates (P, C) of points w.r.t. a closed, consistently oriented triangle cage."""
    eps = jnp.asarray(1e-6 if points.dtype == jnp.float32 else 1e-10, points.dtype)
    return jax.lax.map(lambda x: _mvc_point(x, cage_vertices, cage_faces, eps), points, batch_size=256)


def cage_deform(weights: Float[Array, "P C"], cage_vertices: Float[Array, "C 3"]) -> Float[Array, "P 3"]:
    """Deformed points x' = λ · p' for a moved cage (C, 3)."""
    return weights @ cage_vertices.astype(weights.dtype)
