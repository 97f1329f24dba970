"""Voxel route: SDF grid against trimesh's exact answer, colours, the mesh round trip."""

import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from sculptjax.core import Mesh
from sculptjax.extract import IsosurfaceOptions, extract_isosurface, mesh_sdf_grid, voxelize
from sculptjax.extract.voxelize import is_closed_manifold, trilinear
from tests.extract.helpers import point_to_mesh, sample_mesh


@pytest.fixture(scope="module")
def box_mesh():
    """A textured box with per-corner UVs: left half of the texture red, right half blue."""
    tm = trimesh.creation.box(extents=(0.8, 0.6, 0.5))
    tm = trimesh.Trimesh(tm.vertices, tm.faces)  # 8 vertices, 12 faces, closed
    f = np.asarray(tm.faces)
    # uv: u from x (red for x < 0, blue for x > 0), v from z
    v = np.asarray(tm.vertices)
    uvs = np.stack([(v[:, 0] + 0.4) / 0.8 * 0.98 + 0.01, (v[:, 2] + 0.25) / 0.5 * 0.98 + 0.01], 1)
    tex = np.zeros((8, 8, 3), np.float32)
    tex[:, :4] = (1.0, 0.0, 0.0)
    tex[:, 4:] = (0.0, 0.0, 1.0)
    return Mesh.create(v, f, uvs=uvs, uv_faces=f, texture=tex)


def test_sdf_matches_exact_everywhere_near_surface(box_mesh):
    bbox = np.array([[-0.6, -0.5, -0.45], [0.6, 0.5, 0.45]])
    fast, _ = mesh_sdf_grid(box_mesh, bbox, 33, coarse_factor=8, beta=0.02)
    exact, _ = mesh_sdf_grid(box_mesh, bbox, 33, coarse_factor=1)
    axes = [np.linspace(bbox[0, k], bbox[1, k], 33) for k in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    tm = trimesh.Trimesh(np.asarray(box_mesh.vertices), np.asarray(box_mesh.faces))
    ref = -trimesh.proximity.signed_distance(tm, pts).reshape(exact.shape)  # trimesh: positive inside
    np.testing.assert_allclose(exact, ref, atol=1e-5)
    near = np.abs(ref) < 0.1
    np.testing.assert_allclose(fast[near], ref[near], atol=1e-5)
    assert np.all(np.sign(fast) == np.sign(ref))


def test_winding_number_sign_on_split_mesh(box_mesh):
    # splitting every face's vertices (as UV seams do) must not change the field
    v = np.asarray(box_mesh.vertices)[np.asarray(box_mesh.faces)].reshape(-1, 3)
    f = np.arange(len(v)).reshape(-1, 3)
    split = Mesh.create(v, f)
    assert not is_closed_manifold(f)
    bbox = np.array([[-0.6] * 3, [0.6] * 3])
    a, _ = mesh_sdf_grid(box_mesh, bbox, 17, coarse_factor=1, with_albedo=False)
    b, _ = mesh_sdf_grid(split, bbox, 17, coarse_factor=1, with_albedo=False, sign="winding_number")
    off = np.abs(a) > 1e-6  # grid points lying exactly on a box face have either sign
    assert np.all(np.sign(a[off]) == np.sign(b[off]))
    near = np.abs(a) < 0.1
    np.testing.assert_allclose(a[near], b[near], atol=1e-4)
    np.testing.assert_allclose(a, b, atol=2e-3)  # libigl's fast-winding-number path is approximate far away


def test_colours_come_from_the_texture(box_mesh):
    field = voxelize(box_mesh, resolution=48)
    pts = jnp.asarray([[-0.3, 0.0, 0.25], [0.3, 0.0, 0.25], [-0.3, 0.3, 0.0], [0.3, -0.3, 0.0]])
    _, alb = field.fn(field.params, pts)
    alb = np.asarray(alb)
    np.testing.assert_allclose(alb[[0, 2]], [[1, 0, 0]] * 2, atol=0.05)
    np.testing.assert_allclose(alb[[1, 3]], [[0, 0, 1]] * 2, atol=0.05)


def test_trilinear_is_exact_on_linear_functions(rng):
    bbox = jnp.asarray([[-1.0, -2.0, 0.0], [1.0, 2.0, 3.0]])
    axes = [np.linspace(float(bbox[0, k]), float(bbox[1, k]), n) for k, n in enumerate((5, 6, 7))]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    lin = jnp.asarray(g @ np.array([0.3, -1.2, 2.0]) + 0.5, jnp.float32)
    p = rng.uniform(np.asarray(bbox[0]), np.asarray(bbox[1]), (100, 3)).astype(np.float32)
    got = trilinear(lin, bbox, jnp.asarray(p))
    np.testing.assert_allclose(np.asarray(got), p @ np.array([0.3, -1.2, 2.0]) + 0.5, atol=1e-5)


def test_round_trip_of_a_sphere_mesh():
    tm = trimesh.creation.icosphere(subdivisions=4, radius=0.5)
    mesh = Mesh.create(tm.vertices, tm.faces)
    field = voxelize(mesh, resolution=64)
    res = extract_isosurface(field, IsosurfaceOptions(resolution=64))
    v, f = np.asarray(res.mesh.vertices), np.asarray(res.mesh.faces)
    d1 = point_to_mesh(sample_mesh(v, f, 5000), tm.vertices, tm.faces).mean()
    d2 = point_to_mesh(sample_mesh(tm.vertices, tm.faces, 5000, seed=1), v, f).mean()
    assert d1 + d2 < 0.005 * 0.5
    assert trimesh.Trimesh(v, f).volume == pytest.approx(tm.volume, rel=0.01)
