import json

import numpy as np
import pytest
import trimesh

from sculptjax.core import Mesh
from sculptjax.errors import InputError, MissingWeightsError, WeightsError
from sculptjax.io import load_mesh, load_safetensors, load_weights, resolve_model_dir, save_mesh, save_safetensors


@pytest.fixture
def textured_box(rng):
    tm = trimesh.creation.box()
    # Per-corner UVs from a random layout, with their own face indices (more UVs than vertices).
    F = len(tm.faces)
    uvs = rng.uniform(0, 1, (3 * F, 2)).astype(np.float32)
    tex = rng.uniform(0, 1, (16, 16, 3)).astype(np.float32)
    return Mesh.create(tm.vertices, tm.faces, uvs=uvs, uv_faces=np.arange(3 * F).reshape(F, 3), texture=tex)


@pytest.mark.parametrize("ext", ["obj", "glb", "gltf"])
def test_textured_round_trip(tmp_path, textured_box, ext):
    m = textured_box
    save_mesh(m, tmp_path / f"box.{ext}")
    back = load_mesh(tmp_path / f"box.{ext}")
    np.testing.assert_allclose(np.asarray(back.vertices)[np.asarray(back.faces)],
                               np.asarray(m.vertices)[np.asarray(m.faces)], atol=1e-6)
    np.testing.assert_allclose(back.corner_uvs(), m.corner_uvs(), atol=1e-6)
    np.testing.assert_allclose(back.texture, np.round(np.asarray(m.texture) * 255) / 255, atol=1e-6)


def test_ply_geometry_round_trip(tmp_path, textured_box):
    save_mesh(textured_box, tmp_path / "box.ply")
    back = load_mesh(tmp_path / "box.ply")
    assert back.num_faces == textured_box.num_faces


def test_bad_meshes(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        load_mesh(tmp_path / "nope.obj")
    (tmp_path / "bad.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    with pytest.raises(InputError):
        load_mesh(tmp_path / "bad.obj")
    (tmp_path / "nan.obj").write_text("v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(InputError, match="not finite"):
        load_mesh(tmp_path / "nan.obj")
    (tmp_path / "x.xyz").write_text("0 0 0\n")
    with pytest.raises(InputError, match="unsupported"):
        load_mesh(tmp_path / "x.xyz")


def test_safetensors_round_trip_and_bf16(tmp_path, rng):
    import ml_dtypes
    t = {"a": rng.normal(size=(3, 4)).astype(np.float32), "b": np.arange(5, dtype=np.int64),
         "c": rng.normal(size=(2, 2)).astype(ml_dtypes.bfloat16)}
    save_safetensors(tmp_path / "w.safetensors", t)
    back = load_safetensors(tmp_path / "w.safetensors")
    for k in t:
        assert back[k].dtype == t[k].dtype
        np.testing.assert_array_equal(back[k], t[k])


def test_pickles_refused(tmp_path):
    import torch
    torch.save({"w": torch.ones(2)}, tmp_path / "m.bin")
    with pytest.raises(WeightsError, match="allow_pickle"):
        load_weights(tmp_path / "m.bin")
    out = load_weights(tmp_path / "m.bin", allow_pickle=True)
    np.testing.assert_array_equal(out["w"], np.ones(2))


def test_resolve_model_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    with pytest.raises(MissingWeightsError, match="never downloads"):
        resolve_model_dir("someone/model")
    snap = tmp_path / "hub" / "models--someone--model" / "snapshots" / "abc" / "unet"
    snap.mkdir(parents=True)
    (tmp_path / "hub" / "models--someone--model" / "refs").mkdir()
    (tmp_path / "hub" / "models--someone--model" / "refs" / "main").write_text("abc")
    assert resolve_model_dir("someone/model", "unet") == snap
    assert resolve_model_dir(str(snap)) == snap


def test_find_safetensors_single_shards_variant_and_bad_index(tmp_path):
    from sculptjax.io import find_safetensors

    w = {"a": np.ones(2, np.float32)}
    assert find_safetensors(tmp_path, "model") is None
    save_safetensors(tmp_path / "model.safetensors", w)
    assert find_safetensors(tmp_path, "model") == ([tmp_path / "model.safetensors"], tmp_path / "model.safetensors")
    assert find_safetensors(tmp_path, "model", "fp16") is None  # the fp32 file is not the variant
    shards = ["model.fp16-00002-of-00002.safetensors", "model.fp16-00001-of-00002.safetensors"]
    for s in shards:
        save_safetensors(tmp_path / s, w)
    index = tmp_path / "model.safetensors.index.fp16.json"  # where save_pretrained(variant="fp16") puts it
    index.write_text(json.dumps({"weight_map": {"a": shards[0], "b": shards[1]}}))
    assert find_safetensors(tmp_path, "model", "fp16") == ([tmp_path / s for s in sorted(shards)], index)
    index.write_text("{not json")
    with pytest.raises(WeightsError, match="index"):
        find_safetensors(tmp_path, "model", "fp16")
