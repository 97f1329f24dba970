"""Mesh operators against libigl / trimesh, and their invariants."""

import igl
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from sculptjax import geometry as G


def _meshes():
    sph = trimesh.creation.icosphere(subdivisions=2)
    rng = np.random.default_rng(3)
    bumpy = sph.vertices * (1 + 0.15 * rng.standard_normal((len(sph.vertices), 1)))
    box = trimesh.creation.box(extents=(1.0, 2.0, 0.5))  # obtuse-free right triangles
    cyl = trimesh.creation.cylinder(radius=0.3, height=1.5, sections=12)  # obtuse triangles
    return [(sph.vertices, sph.faces), (bumpy, sph.faces), (box.vertices, box.faces), (cyl.vertices, cyl.faces)]


@pytest.mark.parametrize("k", range(4))
def test_cotangent_laplacian_matches_igl(k):
    v, f = _meshes()[k]
    ref = igl.cotmatrix(np.asarray(v, np.float64), np.asarray(f, np.int64)).toarray()
    ours = G.cotangent_laplacian_scipy(v, f).toarray()
    np.testing.assert_allclose(ours, ref, atol=1e-10)
    with jax.enable_x64(True):
        dense = np.asarray(G.cotangent_laplacian(jnp.asarray(v), jnp.asarray(f)).todense())
        np.testing.assert_allclose(dense, ref, atol=1e-10)
        x = np.random.default_rng(0).standard_normal((len(v), 3))
        w = G.cotangent_weights(jnp.asarray(v), jnp.asarray(f))
        np.testing.assert_allclose(np.asarray(G.laplacian_apply(w, jnp.asarray(f), jnp.asarray(x))), ref @ x, atol=1e-9)
    # null space: constants
    np.testing.assert_allclose(ours @ np.ones(len(v)), 0.0, atol=1e-10)


@pytest.mark.parametrize("k", range(4))
@pytest.mark.parametrize("kind,igl_kind", [("voronoi", igl.MASSMATRIX_TYPE_VORONOI),
                                           ("barycentric", igl.MASSMATRIX_TYPE_BARYCENTRIC)])
def test_mass_matrix_matches_igl(k, kind, igl_kind):
    v, f = _meshes()[k]
    ref = igl.massmatrix(np.asarray(v, np.float64), np.asarray(f, np.int64), igl_kind).diagonal()
    with jax.enable_x64(True):
        ours = np.asarray(G.mass_matrix(jnp.asarray(v), jnp.asarray(f), kind))
    np.testing.assert_allclose(ours, ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ours.sum(), G.face_areas(jnp.asarray(v), jnp.asarray(f)).sum(), rtol=1e-5)


def test_normals_match_trimesh():
    v, f = _meshes()[1]
    tm = trimesh.Trimesh(v, f, process=False)
    fn = np.asarray(G.face_normals(jnp.asarray(v, jnp.float32), jnp.asarray(f)))
    vn = np.asarray(G.vertex_normals(jnp.asarray(v, jnp.float32), jnp.asarray(f)))
    np.testing.assert_allclose(fn, tm.face_normals, atol=1e-5)
    # trimesh weights vertex normals by angle by default, so compare with our own area weighting
    acc = np.zeros_like(v)
    cr = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    for c in range(3):
        np.add.at(acc, f[:, c], cr)
    np.testing.assert_allclose(vn, acc / np.linalg.norm(acc, axis=1, keepdims=True), atol=1e-5)


def test_adjacency_and_watertight():
    sph = trimesh.creation.icosphere(subdivisions=1)
    assert G.is_edge_manifold_closed(sph.faces)
    assert len(G.unique_edges(sph.faces)) == len(sph.edges_unique)
    A = G.vertex_adjacency(sph.faces, len(sph.vertices))
    assert (A != A.T).nnz == 0 and A.sum() == 2 * len(sph.edges_unique)
    assert len(G.boundary_edges(sph.faces)) == 0
    opened = sph.faces[1:]
    assert not G.is_edge_manifold_closed(opened)
    assert len(G.boundary_edges(opened)) == 3
    flipped = sph.faces.copy()
    flipped[0] = flipped[0][::-1]
    assert not G.is_edge_manifold_closed(flipped)
