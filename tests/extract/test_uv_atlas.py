"""xatlas atlas: per-corner UVs consistent with the faces, options reach xatlas."""

import numpy as np
import pytest
import trimesh

from sculptjax.core import Mesh
from sculptjax.errors import InputError
from sculptjax.extract import ChartOptions, PackOptions, uv_atlas


@pytest.fixture(scope="module")
def sphere():
    tm = trimesh.creation.icosphere(subdivisions=3)
    return Mesh.create(tm.vertices, tm.faces)


def _uv_area(m):
    t = np.asarray(m.uvs)[np.asarray(m.uv_faces)]
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def test_atlas_keeps_geometry_and_gives_valid_uvs(sphere):
    m = uv_atlas(sphere, pack=PackOptions(resolution=512, padding=2))
    np.testing.assert_array_equal(np.asarray(m.faces), np.asarray(sphere.faces))
    np.testing.assert_array_equal(np.asarray(m.vertices), np.asarray(sphere.vertices))
    uv = np.asarray(m.uvs)
    assert uv.min() >= 0.0 and uv.max() <= 1.0
    assert m.uv_faces.shape == m.faces.shape
    area = _uv_area(m)
    # no degenerate UV triangle; xatlas may mirror whole charts, but within a chart (a connected
    # component of uv_faces) the orientation is constant
    assert np.all(np.abs(area) > 0)
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    uf = np.asarray(m.uv_faces)
    e = np.concatenate([uf[:, [0, 1]], uf[:, [1, 2]]])
    n, lab = connected_components(coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(uv),) * 2),
                                  directed=False)
    chart = lab[uf[:, 0]]
    for c in range(n):
        s = np.sign(area[chart == c])
        assert np.all(s == s[0])
    assert n > 1
    # packed without overlap: the UV area is below the unit square's
    assert np.abs(area).sum() < 1.0
    # seams exist on a sphere: more UV points than vertices
    assert m.uvs.shape[0] > m.vertices.shape[0]


def test_each_uv_vertex_belongs_to_one_position(sphere):
    m = uv_atlas(sphere)
    f, uf = np.asarray(m.faces).ravel(), np.asarray(m.uv_faces).ravel()
    owner = np.full(m.uvs.shape[0], -1)
    owner[uf] = f
    assert np.array_equal(owner[uf], f)


def test_chart_options_reach_xatlas(sphere):
    few = uv_atlas(sphere, chart=ChartOptions())
    many = uv_atlas(sphere, chart=ChartOptions(max_chart_area=0.05))
    assert many.uvs.shape[0] > few.uvs.shape[0]  # smaller charts -> more seam vertices


def test_padding_changes_packing(sphere):
    tight = uv_atlas(sphere, pack=PackOptions(resolution=256, padding=0))
    loose = uv_atlas(sphere, pack=PackOptions(resolution=256, padding=8))
    assert np.abs(_uv_area(loose)).sum() < np.abs(_uv_area(tight)).sum()


def test_empty_mesh_is_refused():
    with pytest.raises(InputError):
        uv_atlas(Mesh.create(np.zeros((3, 3)), np.zeros((0, 3), np.int32)))
