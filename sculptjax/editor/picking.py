"""Clicks in the 3-D view: where a ray meets the surface, and which joint it points at.

Notation: a ray ``o + t·d`` (world space, d normalised here); V vertices, F faces. Intersections
use the Möller–Trumbore test on every face at once (numpy, float64).
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
from jaxtyping import Float, Int

__all__ = ["ray_hits", "surface_point", "interior_point", "nearest_joint"]


def ray_hits(vertices: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"], origin, direction) -> np.ndarray:
    """Sorted ray parameters t > 0 at which the ray crosses a face (distances along unit d)."""
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    o = np.asarray(origin, np.float64)
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = b - a, c - a
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - a
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    v = (q @ d) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
    return np.sort(t[hit])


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
