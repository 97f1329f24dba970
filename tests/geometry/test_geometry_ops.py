"""Mesh operators against libigl / trimesh, and their invariants."""

import igl
import jax
import numpy as np
import pytest
import trimesh

from sculptjax import geometry as G

# One compiled program per mesh and check: the operators run op by op otherwise, one tiny
# program per primitive and shape.
_dense_laplacian = jax.jit(lambda v, f: G.cotangent_laplacian(v, f).todense())
_apply_laplacian = jax.jit(lambda v, f, x: G.laplacian_apply(G.cotangent_weights(v, f), f, x))
_mass_and_area = jax.jit(lambda v, f, kind: (G.mass_matrix(v, f, kind), G.face_areas(v, f).sum()),
                         static_argnums=2)
_normals = jax.jit(lambda v, f: (G.face_normals(v, f), G.vertex_normals(v, f)))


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
        dense = np.asarray(_dense_laplacian(np.asarray(v, np.float64), np.asarray(f, np.int64)))
        np.testing.assert_allclose(dense, ref, atol=1e-10)
        x = np.random.default_rng(0).standard_normal((len(v), 3))
        lx = _apply_laplacian(np.asarray(v, np.float64), np.asarray(f, np.int64), x)
        np.testing.assert_allclose(np.asarray(lx), ref @ x, atol=1e-9)
    # null space: constants
    np.testing.assert_allclose(ours @ np.ones(len(v)), 0.0, atol=1e-10)


@pytest.mark.parametrize("k", range(4))
@pytest.mark.parametrize("kind,igl_kind", [("voronoi", igl.MASSMATRIX_TYPE_VORONOI),
                                           ("barycentric", igl.MASSMATRIX_TYPE_BARYCENTRIC)])
def test_mass_matrix_matches_igl(k, kind, igl_kind):
    v, f = _meshes()[k]
    ref = igl.massmatrix(np.asarray(v, np.float64), np.asarray(f, np.int64), igl_kind).diagonal()
    with jax.enable_x64(True):
        ours, area = _mass_and_area(np.asarray(v, np.float64), np.asarray(f, np.int64), kind)
        ours = np.asarray(ours)
    np.testing.assert_allclose(ours, ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ours.sum(), float(area), rtol=1e-5)


def test_normals_match_trimesh():
    v, f = _meshes()[1]
    tm = trimesh.Trimesh(v, f, process=False)
    fn, vn = map(np.asarray, _normals(np.asarray(v, np.float32), np.asarray(f, np.int32)))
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
