"""`sculptjax extract`: a mesh through the voxel route to OBJ/GLB; user errors exit 2 in one line."""

import json

import numpy as np
import pytest
import trimesh

from sculptjax.cli import main
from sculptjax.extract.sources import field_loaders, load_field
from sculptjax.errors import InputError

SMALL = ["voxel_resolution=32", "isosurface.resolution=32", "bake.texture_size=64", "bake.gutter=2"]


@pytest.fixture(scope="module")
def sphere_obj(tmp_path_factory):
    p = tmp_path_factory.mktemp("src") / "ball.ply"
    trimesh.creation.icosphere(subdivisions=3, radius=0.5).export(p)
    return p


def test_extract_mesh_to_obj_and_glb(sphere_obj, tmp_path, capsys):
    rc = main(["extract", str(sphere_obj), *SMALL, "--out", str(tmp_path), "--no-progress"])
    assert rc == 0
    rep = json.loads((tmp_path / "extract.json").read_text())
    assert rep["loader"].startswith("mesh") and rep["faces"] > 100 and rep["texture"] == [64, 64, 3]
    for f in ("mesh.obj", "mesh.mtl", "mesh.glb"):
        assert (tmp_path / f).exists()
    tm = trimesh.load(tmp_path / "mesh.glb", force="mesh")
    assert abs(np.linalg.norm(tm.vertices, axis=1).mean() - 0.5) < 0.01
    assert tm.visual.uv is not None


def test_empty_isosurface_is_one_line_exit_2(sphere_obj, tmp_path, capsys):
    rc = main(["extract", str(sphere_obj), "--out", str(tmp_path / "o"), "--no-progress", "--set", *SMALL,
               "isosurface.threshold=60"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and "ranges from" in err and "threshold=" in err
    assert not list((tmp_path / "o").glob("mesh.*"))  # nothing partial written


def test_missing_source_and_bad_key(tmp_path, capsys):
    assert main(["extract", str(tmp_path / "nope.obj"), "--out", str(tmp_path)]) == 2
    assert "does not exist" in capsys.readouterr().err
    p = tmp_path / "x.ply"
    trimesh.creation.box().export(p)
    assert main(["extract", str(p), "isosurface.bogus=1", "--out", str(tmp_path)]) == 2
    assert "bogus" in capsys.readouterr().err


def test_loader_hook(tmp_path, monkeypatch):
    """A module exposing FIELD_LOADER is consulted before the mesh loader."""
    import sys
    import types

    from sculptjax.extract import sphere_field

    mod = types.ModuleType("fake_field_ckpt")
    mod.FIELD_LOADER = ("fake", lambda p: p.suffix == ".ckpt", lambda p, o: sphere_field(radius=0.3))
    monkeypatch.setitem(sys.modules, "fake_field_ckpt", mod)
    ck = tmp_path / "a.ckpt"
    ck.write_bytes(b"x")
    names = [lo.name for lo in field_loaders(("fake_field_ckpt",))]
    # The hook comes after the built-in NeRF loader and before the mesh loader, which is last.
    assert names[-2] == "fake" and names[-1].startswith("mesh")
    f, kind = load_field(ck, None, extra_modules=("fake_field_ckpt",))
    assert kind == "fake" and float(f.params["sdf"]["radius"]) == pytest.approx(0.3)
    with pytest.raises(InputError):
        load_field(ck)  # without the hook nothing reads .ckpt
