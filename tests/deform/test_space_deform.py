"""Mean value coordinates, lattice FFD and rigid edits."""

import jax
import jax.numpy as jnp
import numpy as np
import trimesh

from sculptjax.core import Camera
from sculptjax.deform import (apply_transform, cage_deform, ffd, lattice_rest, lattice_weights,
                              mean_value_coordinates, rotation_transform, scale_transform,
                              surface_centroid, translation_transform)


def test_mvc_linear_precision_and_partition(rng):
    cage = trimesh.creation.icosphere(subdivisions=1, radius=1.0)
    cage.vertices = cage.vertices * np.array([1.0, 0.7, 1.4])  # not symmetric
    pts = rng.uniform(-0.5, 0.5, (200, 3)).astype(np.float32)
    W = mean_value_coordinates(jnp.asarray(pts), jnp.asarray(cage.vertices, jnp.float32), jnp.asarray(cage.faces))
    assert W.shape == (200, len(cage.vertices))
    np.testing.assert_allclose(np.asarray(W.sum(1)), 1.0, atol=1e-5)
    # linear precision: the unmoved cage reproduces the points
    np.testing.assert_allclose(np.asarray(cage_deform(W, jnp.asarray(cage.vertices, jnp.float32))), pts, atol=1e-5)
    # inside a convex cage, MVC are positive
    assert float(W.min()) > 0
    # an affine map of the cage maps the points by the same affine map
    A = np.array([[1.1, 0.2, 0.0], [0.0, 0.9, 0.3], [0.1, 0.0, 1.2]], np.float32)
    t = np.array([0.3, -0.1, 0.5], np.float32)
    moved = cage_deform(W, jnp.asarray(cage.vertices @ A.T + t, jnp.float32))
    np.testing.assert_allclose(np.asarray(moved), pts @ A.T + t, atol=1e-4)


def test_mvc_on_nonconvex_cage_keeps_linear_precision(rng):
    box = trimesh.creation.box(extents=(2, 2, 2))
    box = trimesh.Trimesh(*trimesh.remesh.subdivide(box.vertices, box.faces))
    v = box.vertices.copy()
    top = v[:, 2] > 0.99
    v[top & (np.abs(v[:, 0]) < 0.1) & (np.abs(v[:, 1]) < 0.1)] -= [0, 0, 0.5]  # a dent
    pts = rng.uniform(-0.6, 0.6, (50, 3)).astype(np.float32)
    W = mean_value_coordinates(jnp.asarray(pts), jnp.asarray(v, jnp.float32), jnp.asarray(box.faces))
    np.testing.assert_allclose(np.asarray(cage_deform(W, jnp.asarray(v, jnp.float32))), pts, atol=1e-4)


def test_lattice_rest_is_exact_and_moves_locally(rng):
    pts = jnp.asarray(rng.uniform(-1, 1, (100, 3)), jnp.float32)
    lo, hi = jnp.array([-1.0, -1, -1]), jnp.array([1.0, 1, 1])
    P = lattice_rest(lo, hi, (3, 2, 4))
    np.testing.assert_allclose(np.asarray(ffd(pts, P, lo, hi)), np.asarray(pts), atol=1e-5)
    W = lattice_weights(pts, lo, hi, (3, 2, 4))
    np.testing.assert_allclose(np.asarray(W.sum((1, 2, 3))), 1.0, atol=1e-5)
    # moving one corner moves points by their Bernstein weight of that corner
    P2 = P.at[3, 2, 4].add(jnp.array([0.0, 0.0, 0.5]))
    d = ffd(pts, P2, lo, hi) - ffd(pts, P, lo, hi)
    np.testing.assert_allclose(np.asarray(d[:, 2]), 0.5 * np.asarray(W[:, 3, 2, 4]), atol=1e-5)
    g = jax.grad(lambda z: ffd(pts, P.at[1, 1, 1, 2].add(z), lo, hi)[:, 2].sum())(0.0)
    np.testing.assert_allclose(float(g), float(W[:, 1, 1, 1].sum()), rtol=1e-4)


def test_rigid_edits_are_exact():
    m = trimesh.creation.box(extents=(1.0, 0.5, 0.2))
    V = jnp.asarray(m.vertices + [0.3, 0.0, 0.5], jnp.float32)
    c = surface_centroid(V, jnp.asarray(m.faces))
    np.testing.assert_allclose(np.asarray(c), [0.3, 0.0, 0.5], atol=1e-6)
    T = rotation_transform("z", 42.0, c)
    V2 = apply_transform(V, T)
    np.testing.assert_allclose(np.asarray(surface_centroid(V2, jnp.asarray(m.faces))), np.asarray(c), atol=1e-6)
    e0, e1 = np.asarray(V[1] - V[0]), np.asarray(V2[1] - V2[0])
    ang = np.degrees(np.arctan2(e1[1], e1[0]) - np.arctan2(e0[1], e0[0]))
    if np.linalg.norm(e0[:2]) > 1e-6:
        assert abs(((ang + 180) % 360) - 180 - 42.0) < 1e-4
    np.testing.assert_allclose(np.linalg.norm(np.asarray(V2 - c), axis=1), np.linalg.norm(np.asarray(V - c), axis=1), atol=1e-6)
    # camera 'z' is the viewing axis: rotating about it keeps depth, turns the image
    cam = Camera.from_spherical(20.0, 30.0, 3.8, 20.0, width=64)
    Tc = rotation_transform("z", 90.0, c, camera=cam)
    view_axis = cam.world_to_camera[2, :3]
    np.testing.assert_allclose(np.asarray(Tc[:3, :3] @ view_axis), np.asarray(view_axis), atol=1e-6)
    Tt = translation_transform([0.0, 0.05, 0.0])
    np.testing.assert_allclose(np.asarray(apply_transform(V, Tt) - V), np.tile([0, 0.05, 0], (len(V), 1)), atol=1e-6)
    Ts = scale_transform(2.0, c)
    np.testing.assert_allclose(np.asarray(apply_transform(V, Ts) - c), 2 * np.asarray(V - c), atol=1e-6)
    # traced angle: differentiable and one compilation for a sweep
    f = jax.jit(lambda a: apply_transform(V, rotation_transform("z", a, c))[0])
    np.testing.assert_allclose(np.asarray(f(42.0)), np.asarray(V2[0]), atol=1e-6)
    assert np.isfinite(np.asarray(jax.jacfwd(f)(10.0))).all()
