"""Carving with manifold3d: watertight result, exact volume, UVs kept, clear error on open meshes."""

import manifold3d as m3d
import numpy as np
import pytest
import trimesh

from sculptjax.core import Mesh
from sculptjax.deform import carve, mold_mesh, to_manifold
from sculptjax.errors import InputError


def _textured_box():
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    v, f = trimesh.remesh.subdivide(box.vertices, box.faces)
    # per-corner UVs from a cube map: each face's corners use its own chart (seams on the edges)
    V, F = np.asarray(v), np.asarray(f)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    ax = np.argmax(np.abs(n), 1)
    uvs, uvf = [], []
    for i, (tri, a) in enumerate(zip(F, ax)):
        o = [k for k in range(3) if k != a]
        for c in tri:
            uvs.append(0.5 + 0.45 * V[c, o] * 0.9 + 0.0)
        uvf.append([3 * i, 3 * i + 1, 3 * i + 2])
    tex = np.random.default_rng(0).uniform(0, 1, (16, 16, 3)).astype(np.float32)
    return Mesh.create(V, F, uvs=np.asarray(uvs), uv_faces=np.asarray(uvf), texture=tex)


@pytest.mark.parametrize("kind", ["star", "sphere", "cylinder"])
def test_carve_watertight_with_difference_volume(kind):
    mesh = _textured_box()
    T = np.eye(4)
    T[:3, 3] = [0.2, 0.1, 0.5]  # half in, half out of the top face
    mold = mold_mesh(kind, size=0.25, depth=0.6, transform=T)
    out = carve(mesh, mold)
    tm = trimesh.Trimesh(np.asarray(out.vertices), np.asarray(out.faces), process=False)
    assert tm.is_watertight and tm.is_winding_consistent
    solid = to_manifold(mesh)
    expect = solid.volume() - (solid ^ mold).volume()
    assert expect < solid.volume() - 1e-3  # something was carved
    assert abs(tm.volume - expect) < 1e-4 * solid.volume()
    # kept faces keep their UVs: every original corner (position, uv) away from the cut survives
    uv_in = np.asarray(mesh.uvs)[np.asarray(mesh.uv_faces)].reshape(-1, 2)
    pos_in = np.asarray(mesh.vertices)[np.asarray(mesh.faces)].reshape(-1, 3)
    uv_out = np.asarray(out.uvs)[np.asarray(out.uv_faces)].reshape(-1, 2)
    pos_out = np.asarray(out.vertices)[np.asarray(out.faces)].reshape(-1, 3)
    far = pos_in[:, 2] < 0.0  # bottom half: untouched by the mold
    key_out = {tuple(np.round(np.concatenate([p, u]), 5)) for p, u in zip(pos_out, uv_out)}
    for p, u in zip(pos_in[far], uv_in[far]):
        assert tuple(np.round(np.concatenate([p, u]), 5)) in key_out
    assert out.texture is not None and np.array_equal(np.asarray(out.texture), np.asarray(mesh.texture))
    assert np.all((np.asarray(out.uvs) >= 0) & (np.asarray(out.uvs) <= 1))


def test_carve_rejects_open_mesh_with_repair_hint():
    box = trimesh.creation.box()
    open_mesh = Mesh.create(box.vertices, box.faces[1:])
    with pytest.raises(InputError, match="not watertight.*fill_holes"):
        carve(open_mesh, mold_mesh("sphere", 0.2))


def test_carve_with_mesh_mold_and_bad_mold_name():
    mesh = _textured_box()
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.5, 0.5]  # a corner bite
    out = carve(mesh, Mesh.create(ball.vertices, ball.faces), transform=T)
    tm = trimesh.Trimesh(np.asarray(out.vertices), np.asarray(out.faces), process=False)
    assert tm.is_watertight
    bite = (4 / 3) * np.pi * 0.3 ** 3 / 8  # one octant of the ball
    assert abs((1.0 - tm.volume) - bite) < 0.1 * bite
    with pytest.raises(InputError, match="unknown mold"):
        mold_mesh("teapot")
