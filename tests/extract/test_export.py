"""Export: OBJ+MTL+PNG and GLB reload through trimesh with UVs and texture intact."""

import numpy as np
import pytest
import trimesh

from sculptjax.core import Mesh
from sculptjax.errors import InputError
from sculptjax.extract import export_mesh, uv_atlas


@pytest.fixture(scope="module")
def textured():
    tm = trimesh.creation.icosphere(subdivisions=2)
    m = uv_atlas(Mesh.create(tm.vertices, tm.faces))
    tex = np.random.default_rng(0).integers(0, 256, (64, 64, 3)).astype(np.float32) / 255.0
    return m.replace(texture=tex)


@pytest.mark.parametrize("fmt", ["obj", "glb"])
def test_reload_keeps_uvs_and_texture(textured, tmp_path, fmt):
    paths = export_mesh(textured, tmp_path, name="obj1", formats=(fmt,))
    assert set(paths) == {fmt}
    if fmt == "obj":
        assert (tmp_path / "obj1.mtl").exists() and list(tmp_path.glob("*.png"))
    loaded = trimesh.load(paths[fmt], force="mesh", process=False)
    assert isinstance(loaded.visual, trimesh.visual.TextureVisuals)
    img = np.asarray(loaded.visual.material.baseColorTexture if fmt == "glb" else loaded.visual.material.image)
    np.testing.assert_array_equal(img[..., :3], np.round(np.asarray(textured.texture) * 255).astype(np.uint8))
    # every corner keeps its position and UV: compare (position, uv) sets per face corner
    f = np.asarray(textured.faces)
    ref = np.concatenate([np.asarray(textured.vertices)[f].reshape(-1, 3),
                          np.asarray(textured.uvs)[np.asarray(textured.uv_faces)].reshape(-1, 2)], 1)
    got = np.concatenate([loaded.vertices[loaded.faces].reshape(-1, 3), loaded.visual.uv[loaded.faces].reshape(-1, 2)], 1)
    assert len(got) == len(ref)
    key = lambda a: a[np.lexsort(np.round(a, 5).T[::-1])]
    np.testing.assert_allclose(key(got), key(ref), atol=1e-5)


def test_bad_format_and_name(textured, tmp_path):
    with pytest.raises(InputError):
        export_mesh(textured, tmp_path, formats=("fbx",))
    with pytest.raises(InputError):
        export_mesh(textured, tmp_path, name="../x")
