"""Face and vertex normals (area-weighted, as trimesh and libigl's PER_VERTEX_NORMALS_WEIGHTING_TYPE_AREA)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

__all__ = ["face_normals", "vertex_normals"]


def _unit(x, eps=1e-20):
    n = jnp.linalg.norm(x, axis=-1, keepdims=True)
    return x / jnp.maximum(n, eps)


def face_normals(vertices: Float[Array, "V 3"], faces: Int[Array, "F 3"]) -> Float[Array, "F 3"]:
    """Unit normal of each face, right-handed in the corner order (outward for CCW-from-outside)."""
    p = vertices[faces]
    return _unit(jnp.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))


def vertex_normals(vertices: Float[Array, "V 3"], faces: Int[Array, "F 3"]) -> Float[Array, "V 3"]:
    """Unit vertex normals: the sum of incident face normals weighted by face area."""
    p = vertices[faces]
    fn = jnp.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])  # length = 2 * area
    acc = jax.ops.segment_sum(jnp.repeat(fn, 3, axis=0), faces.reshape(-1), vertices.shape[0])
    return _unit(acc)
