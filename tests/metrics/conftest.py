"""Tiny DINO / CLIP / MiDaS folders shared by the metric tests (built once per session)."""

import pytest

from tests.metrics.helpers import clip_folder, dpt_folder, vit_folder


@pytest.fixture(scope="session")
def tiny_folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("metric_models")
    refs = {"dino": vit_folder(root / "dino", seed=1), "clip": clip_folder(root / "clip", seed=2),
            "midas": dpt_folder(root / "midas", seed=3)}
    return {k: str(root / k) for k in refs}, refs


@pytest.fixture(scope="session")
def tiny_models(tiny_folders):
    from sculptjax.models import load_clip_vision, load_dino, load_midas

    paths, _ = tiny_folders
    return {"dino": load_dino(paths["dino"]), "clip": load_clip_vision(paths["clip"]),
            "midas": load_midas(paths["midas"])}
