"""Chamfer distance between two triangle meshes, from surface samples (host, numpy).

Notation: A, B the two surfaces. ``a_to_b`` is the mean over N points sampled uniformly on A
(area-weighted) of their distance to the surface B (point-to-triangle, not to B's samples), and
``b_to_a`` the same the other way; the symmetric Chamfer distance is their mean.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from jaxtyping import Array, Float, Int

__all__ = ["ChamferDistance", "chamfer_distance"]


class ChamferDistance(NamedTuple):
    """a_to_b, b_to_a: mean distance of A's samples to B and of B's samples to A (world units)."""

    a_to_b: float
    b_to_a: float

    @property
    def symmetric(self) -> float:
        """0.5 (a_to_b + b_to_a)."""
        return 0.5 * (self.a_to_b + self.b_to_a)


def _surface_samples(vertices, faces, n: int, seed: int) -> np.ndarray:
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
    return np.asarray(trimesh.sample.sample_surface(mesh, n, seed=seed)[0])


def _mean_distance(points, vertices, faces) -> float:
    import igl

    d2, _, _ = igl.point_mesh_squared_distance(points, np.asarray(vertices, np.float64), np.asarray(faces, np.int64))
    return float(np.sqrt(d2).mean())


def chamfer_distance(a_vertices: Float[Array, "Va 3"], a_faces: Int[Array, "Fa 3"], b_vertices: Float[Array, "Vb 3"],
                     b_faces: Int[Array, "Fb 3"], *, num_samples: int = 20000, seed: int = 0) -> ChamferDistance:
    """Chamfer distance of meshes A and B from ``num_samples`` points on each (seeds ``seed`` on A,
    ``seed + 1`` on B), measured to the other mesh's surface (libigl's point-mesh distance)."""
    pa = _surface_samples(a_vertices, a_faces, num_samples, seed)
    pb = _surface_samples(b_vertices, b_faces, num_samples, seed + 1)
    return ChamferDistance(_mean_distance(pa, b_vertices, b_faces), _mean_distance(pb, a_vertices, a_faces))
