"""Clicks in the 3-D view: where a ray meets the surface, and which joint it points at.

Notation: a ray ``o + t·d`` (world space, d normalised here); V vertices, F faces. Which faces
the ray crosses comes from trimesh's embree ray queries (``RayMeshIntersector``, as the rig's
visibility test); each crossing's t is then the exact float64 intersection with its face's plane,
since embree works in float32.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
from jaxtyping import Float, Int

__all__ = ["ray_hits", "surface_point", "interior_point", "nearest_joint"]


def _crossed_faces(V: np.ndarray, F: np.ndarray, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Indices of every face the ray crosses (embree, all hits along the ray)."""
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    tri = trimesh.Trimesh(V, F, process=False, validate=False)
    _, _, faces = RayMeshIntersector(tri).intersects_location(o[None], d[None], multiple_hits=True)
    return np.unique(np.asarray(faces, np.int64))


def ray_hits(vertices: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"], origin, direction) -> np.ndarray:
    """Sorted ray parameters t > 0 at which the ray crosses a face (distances along unit d)."""
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    o = np.asarray(origin, np.float64)
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    if F.size == 0:
        return np.empty(0)
    hit = _crossed_faces(V, F, o, d)
    a, b, c = V[F[hit, 0]], V[F[hit, 1]], V[F[hit, 2]]
    n = np.cross(b - a, c - a)
    denom = n @ d
    ok = np.abs(denom) > 1e-15 * np.linalg.norm(n, axis=1)
    t = np.einsum("ij,ij->i", n[ok], a[ok] - o) / denom[ok]
    return np.sort(t[t > 1e-9])


def surface_point(vertices, faces, origin, direction) -> Optional[np.ndarray]:
    """The first point where the ray enters the surface, or None when it misses."""
    t = ray_hits(vertices, faces, origin, direction)
    if t.size == 0:
        return None
    d = np.asarray(direction, np.float64)
    return np.asarray(origin, np.float64) + t[0] * d / np.linalg.norm(d)


def interior_point(vertices, faces, origin, direction) -> Optional[np.ndarray]:
    """Midway between where the ray enters the surface and where it next leaves it.

    This is where a new joint goes when the user clicks the surface: inside the limb under the
    cursor. None when the ray misses, the entry point itself when there is no exit (open mesh).
    """
    t = ray_hits(vertices, faces, origin, direction)
    if t.size == 0:
        return None
    # coincident hits (a ray through an edge hits both faces) count once
    t = t[np.concatenate([[True], np.diff(t) > 1e-9])]
    mid = t[0] if t.size == 1 else 0.5 * (t[0] + t[1])
    d = np.asarray(direction, np.float64)
    return np.asarray(origin, np.float64) + mid * d / np.linalg.norm(d)


def nearest_joint(positions: Float[np.ndarray, "J 3"], names: Sequence[str], origin, direction,
                  max_distance: float) -> Optional[str]:
    """The joint closest to the ray (perpendicular distance), if within ``max_distance``."""
    P = np.asarray(positions, np.float64)
    if P.size == 0:
        return None
    o = np.asarray(origin, np.float64)
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    w = P - o
    along = np.clip(w @ d, 0.0, None)
    dist = np.linalg.norm(w - along[:, None] * d, axis=1)
    j = int(np.argmin(dist))
    return names[j] if dist[j] <= max_distance else None
