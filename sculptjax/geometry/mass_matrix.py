"""Lumped mass matrices of a triangle mesh (libigl's ``massmatrix``).

Notation: V vertices, F faces, A_f the area of face f. ``barycentric``: each corner gets A_f / 3.
``voronoi`` (Meyer et al. 2003, the "mixed" Voronoi area, libigl's default for triangles): a
non-obtuse face gives corner i ``(|e_ij|² cot θ_k + |e_ik|² cot θ_j) / 8``; an obtuse face gives
A_f / 2 to the obtuse corner and A_f / 4 to the other two. Returned as the (V,) diagonal.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

__all__ = ["face_areas", "mass_matrix", "voronoi_mass_numpy"]


def face_areas(vertices: Float[Array, "V 3"], faces: Int[Array, "F 3"]) -> Float[Array, "F"]:
    """Area of each triangle."""
    p = vertices[faces]
    return 0.5 * jnp.linalg.norm(jnp.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=-1)


def mass_matrix(vertices: Float[Array, "V 3"], faces: Int[Array, "F 3"],
                kind: str = "voronoi") -> Float[Array, "V"]:
    """Diagonal of the lumped mass matrix, (V,). ``kind``: 'voronoi' (default) or 'barycentric'."""
    n = vertices.shape[0]
    area = face_areas(vertices, faces)
    if kind == "barycentric":
        per = jnp.repeat(area[:, None] / 3.0, 3, axis=1)
    elif kind == "voronoi":
        p = vertices[faces]
        # squared length of the edge opposite corner c
        l2 = jnp.stack([jnp.sum((p[:, (c + 1) % 3] - p[:, (c + 2) % 3]) ** 2, -1) for c in range(3)], -1)
        # cosine-sign test for obtuse corners: l_c² > l_a² + l_b²
        obtuse = jnp.stack([l2[:, c] > l2[:, (c + 1) % 3] + l2[:, (c + 2) % 3] for c in range(3)], -1)
        any_obtuse = jnp.any(obtuse, -1, keepdims=True)
        # cot at corner c = (l_a² + l_b² - l_c²) / (4 A)
        safe = jnp.where(area > 0, area, 1.0)[:, None]
        cot = (jnp.roll(l2, -1, 1) + jnp.roll(l2, -2, 1) - l2) / (4.0 * safe)
        # corner i: edges i->j (opposite k) and i->k (opposite j)
        vor = jnp.stack([(l2[:, (i + 2) % 3] * cot[:, (i + 2) % 3]
                          + l2[:, (i + 1) % 3] * cot[:, (i + 1) % 3]) / 8.0 for i in range(3)], -1)
        mixed = jnp.where(obtuse, area[:, None] / 2.0, area[:, None] / 4.0)
        per = jnp.where(any_obtuse, mixed, vor)
        per = jnp.where(area[:, None] > 0, per, 0.0)
    else:
        from sculptjax.errors import InputError
        raise InputError(f"mass matrix kind must be 'voronoi' or 'barycentric', got {kind!r}")
    return jax.ops.segment_sum(per.reshape(-1), faces.reshape(-1), n)


def voronoi_mass_numpy(vertices, faces) -> np.ndarray:
    """Host float64 ``mass_matrix(..., 'voronoi')``: the (V,) diagonal, for scipy systems."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    p = v[f]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=-1)
    l2 = np.stack([np.sum((p[:, (c + 1) % 3] - p[:, (c + 2) % 3]) ** 2, -1) for c in range(3)], -1)
    obtuse = np.stack([l2[:, c] > l2[:, (c + 1) % 3] + l2[:, (c + 2) % 3] for c in range(3)], -1)
    safe = np.where(area > 0, area, 1.0)[:, None]
    cot = (np.roll(l2, -1, 1) + np.roll(l2, -2, 1) - l2) / (4.0 * safe)
    vor = np.stack([(l2[:, (i + 2) % 3] * cot[:, (i + 2) % 3] + l2[:, (i + 1) % 3] * cot[:, (i + 1) % 3]) / 8.0
                    for i in range(3)], -1)
    mixed = np.where(obtuse, area[:, None] / 2.0, area[:, None] / 4.0)
    per = np.where(np.any(obtuse, -1, keepdims=True), mixed, vor)
    per = np.where(area[:, None] > 0, per, 0.0)
    return np.bincount(f.reshape(-1), per.reshape(-1), minlength=v.shape[0])
