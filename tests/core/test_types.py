import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sculptjax.core import Camera, Mesh, Scene, SceneObject, Skeleton
from sculptjax.errors import InputError

TRI = np.array([[0, 1, 2], [0, 2, 3]])
QUAD = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)


def test_mesh_create_and_pytree():
    m = Mesh.create(QUAD, TRI, uvs=QUAD[:, :2], uv_faces=TRI, texture=np.ones((4, 4, 3)))
    leaves = jax.tree_util.tree_leaves(m)
    assert len(leaves) == 5  # vertex colours are None
    doubled = jax.jit(lambda m: m.replace(vertices=m.vertices * 2))(m)
    np.testing.assert_allclose(doubled.vertices, QUAD * 2)
    assert m.faces.dtype == jnp.int32 and m.vertices.dtype == jnp.float32
    np.testing.assert_allclose(m.corner_uvs()[1, 2], [0, 1])


@pytest.mark.parametrize("verts,faces,match", [
    (QUAD, np.array([[0, 1, 4]]), r"faces\[0\]"),
    (QUAD, np.array([[0, -1, 2]]), "indexes outside"),
    (np.array([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]]), r"vertices\[0\]"),
    (QUAD[:, :2], TRI, r"\(V, 3\)"),
    (QUAD, TRI[:, :2], r"\(F, 3\)"),
])
def test_mesh_bad_input(verts, faces, match):
    with pytest.raises(InputError, match=match):
        Mesh.create(verts, faces)


def test_mesh_uv_validation():
    with pytest.raises(InputError, match="together"):
        Mesh.create(QUAD, TRI, uvs=QUAD[:, :2])
    with pytest.raises(InputError, match="uv_faces"):
        Mesh.create(QUAD, TRI, uvs=QUAD[:3, :2], uv_faces=TRI)
    with pytest.raises(InputError, match="texture"):
        Mesh.create(QUAD, TRI, uvs=QUAD[:, :2], uv_faces=TRI, texture=np.ones((4, 4)))


def test_mesh_transformed():
    m = Mesh.create(QUAD, TRI)
    T = np.eye(4)
    T[:3, 3] = [1, 2, 3]
    np.testing.assert_allclose(m.transformed(T).vertices, QUAD + [1, 2, 3])


def test_skeleton_validation_and_round_trip():
    sk = Skeleton.create(["root", "a", "b"], [-1, 0, 1], positions=[[0, 0, 0], [0, 0, 1], [0, 0, 2]])
    assert sk.index("b") == 2
    again = Skeleton.from_dict(sk.to_dict())
    np.testing.assert_array_equal(again.rest_transforms, sk.rest_transforms)
    assert again.names == sk.names and again.parents == sk.parents
    with pytest.raises(InputError, match="unknown joint 'c'"):
        sk.index("c")
    with pytest.raises(InputError, match="precede"):
        Skeleton.create(["a", "b"], [1, -1], positions=np.zeros((2, 3)))
    with pytest.raises(InputError, match="unique"):
        Skeleton.create(["a", "a"], [-1, 0], positions=np.zeros((2, 3)))


def test_scene_validation():
    cam = Camera.from_spherical(0.0, 0.0, 3.0, 30.0, width=8, height=6)
    m = Mesh.create(QUAD, TRI)
    s = Scene.create([m, SceneObject(m, jnp.eye(4), "b")], cam, background=np.zeros((6, 8, 3)))
    assert len(s.objects) == 2 and s.objects[0].name == "object0"
    with pytest.raises(InputError, match="background"):
        Scene.create([m], cam, background=np.zeros((8, 8, 3)))
    with pytest.raises(InputError, match="Mesh or SceneObject"):
        Scene.create(["not a mesh"], cam)


def test_scene_create_under_grad_and_ray_directions_strict():
    cam = Camera.from_spherical(0.0, 0.0, 3.0, 30.0, width=4, height=3)
    m = Mesh.create(QUAD, TRI)

    def f(tx):
        T = jnp.eye(4).at[0, 3].set(tx)
        s = Scene.create([SceneObject(m, T, "a")], cam)
        return s.objects[0].world_mesh().vertices.sum()

    np.testing.assert_allclose(jax.grad(f)(0.5), 4.0)  # four vertices move with tx
    d = cam.ray_directions()
    assert d.shape == (3, 4, 3) and d.dtype == jnp.float32
    np.testing.assert_allclose(jnp.linalg.norm(d, axis=-1), 1.0, rtol=1e-6)
