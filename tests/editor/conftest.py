"""The demo creature written to disk once per session, as `sculptjax demo` lays it out."""

import json

import numpy as np

import pytest


@pytest.fixture(scope="session")
def demo_dir(tmp_path_factory):
    from sculptjax.demo import build_demo_asset
    from sculptjax.io import save_mesh

    a = build_demo_asset(texture_size=64, background_size=16)
    d = tmp_path_factory.mktemp("demo_run")
    (d / "asset").mkdir()
    save_mesh(a.mesh, d / "asset" / "creature.glb")
    (d / "asset" / "skeleton.json").write_text(json.dumps(a.skeleton.to_dict()))
    return d


@pytest.fixture(scope="session")
def demo_inputs(demo_dir):
    from sculptjax.editor import load_inputs

    return load_inputs(demo_dir)


@pytest.fixture(scope="session")
def same_points():
    """assert_same(a, b, tol): every point of a has one of b within tol and back (mesh files
    split vertices at UV seams and loading welds them again, so order and count may differ)."""
    from scipy.spatial import cKDTree

    def assert_same(a, b, tol):
        a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
        assert cKDTree(b).query(a)[0].max() <= tol
        assert cKDTree(a).query(b)[0].max() <= tol
    return assert_same
