"""Shared helpers of the extract tests: true-surface samples and Chamfer distances."""

import igl
import numpy as np


def sample_mesh(verts, faces, n, seed=0):
    """n area-uniform random points on a triangle mesh (numpy)."""
    rng = np.random.default_rng(seed)
    v = np.asarray(verts, np.float64)
    f = np.asarray(faces, np.int64)
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    idx = rng.choice(len(f), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], 1)
    return (w[:, :, None] * tri[idx]).sum(1)


def point_to_mesh(points, verts, faces):
    d2, _, _ = igl.point_mesh_squared_distance(np.asarray(points, np.float64), np.asarray(verts, np.float64),
                                               np.asarray(faces, np.int64))
    return np.sqrt(d2)


def sphere_samples(n, radius, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return radius * d / np.linalg.norm(d, axis=1, keepdims=True)


def torus_samples(n, major, minor, seed=0):
    """Area-uniform samples on a z-axis torus (rejection on the tube angle)."""
    rng = np.random.default_rng(seed)
    out = []
    while sum(len(o) for o in out) < n:
        u, v, w = rng.random(4 * n) * 2 * np.pi, rng.random(4 * n) * 2 * np.pi, rng.random(4 * n)
        keep = w < (major + minor * np.cos(v)) / (major + minor)
        u, v = u[keep], v[keep]
        out.append(np.stack([(major + minor * np.cos(v)) * np.cos(u), (major + minor * np.cos(v)) * np.sin(u),
                             minor * np.sin(v)], 1))
    return np.concatenate(out)[:n]


def sphere_distance(points, radius):
    return np.abs(np.linalg.norm(points, axis=1) - radius)


def torus_distance(points, major, minor):
    q = np.linalg.norm(points[:, :2], axis=1) - major
    return np.abs(np.sqrt(q * q + points[:, 2] ** 2) - minor)
