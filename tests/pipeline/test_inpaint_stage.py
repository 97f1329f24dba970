"""Which background fill the pipeline's inpaint stage picks, where it finds the SDXL inpainting folder,
and the defaults the pipeline config and its YAML give (lit coarse render, automatic fill)."""

from pathlib import Path

import numpy as np
import pytest

from sculptjax.config import load_config
from sculptjax.errors import ConfigError, MissingWeightsError
from sculptjax.io.images import save_image
from sculptjax.pipeline.config import PipelineConfig
from sculptjax.pipeline.inpaint_stage import SDXL_INPAINT_FOLDER, inpaint_method, stage_inpaint
from sculptjax.pipeline.sculpt import load_pipeline_config
from sculptjax.pipeline.stages import run_stage

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def empty_cache(tmp_path, monkeypatch):
    """A Hugging Face cache with nothing in it."""
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    return tmp_path / "hub"


def test_defaults_are_the_lit_render_and_the_automatic_fill():
    for cfg in (PipelineConfig(), load_pipeline_config(REPO / "configs" / "pipeline" / "default.yaml")):
        assert cfg.render.shading == "official"
        assert cfg.inpaint.method == "auto" and cfg.inpaint.classical == "biharmonic"
        assert cfg.inpaint.sdxl.strength == 0.99 and "background" in cfg.inpaint.sdxl.prompt


def test_auto_falls_back_to_the_classical_method(empty_cache):
    assert inpaint_method(PipelineConfig()) == ("biharmonic", None)
    cfg = load_config(PipelineConfig, None, ["inpaint.classical=telea"])
    assert inpaint_method(cfg) == ("telea", None)
    cfg = load_config(PipelineConfig, None, ["inpaint.method=biharmonic"])
    assert inpaint_method(cfg) == ("biharmonic", None)


def test_auto_finds_the_folder_in_enhance_weights_and_in_the_cache(empty_cache, tmp_path):
    (tmp_path / "w" / SDXL_INPAINT_FOLDER).mkdir(parents=True)
    cfg = load_config(PipelineConfig, None, [f"enhance.weights={tmp_path / 'w'}"])
    assert inpaint_method(cfg) == ("sdxl", tmp_path / "w" / SDXL_INPAINT_FOLDER)
    snap = empty_cache / "models--diffusers--stable-diffusion-xl-1.0-inpainting-0.1" / "snapshots" / "abc"
    snap.mkdir(parents=True)
    assert inpaint_method(PipelineConfig()) == ("sdxl", snap)
    cfg = load_config(PipelineConfig, None, ["inpaint.method=telea"])  # a classical method is never overridden
    assert inpaint_method(cfg) == ("telea", None)


def test_bad_method_and_missing_folders(empty_cache, tmp_path):
    with pytest.raises(ConfigError, match="inpaint.method='lama'"):
        inpaint_method(load_config(PipelineConfig, None, ["inpaint.method=lama"]))
    with pytest.raises(ConfigError, match="inpaint.classical"):
        inpaint_method(load_config(PipelineConfig, None, ["inpaint.classical=sdxl"]))
    with pytest.raises(MissingWeightsError, match="inpaint.method=sdxl needs"):
        inpaint_method(load_config(PipelineConfig, None, ["inpaint.method=sdxl"]))
    with pytest.raises(MissingWeightsError, match="does not exist"):
        inpaint_method(load_config(PipelineConfig, None, [f"inpaint.weights={tmp_path / 'nowhere'}"]))


def test_classical_stage_records_its_method(tmp_path):
    r = np.random.default_rng(0)
    img = r.random((24, 24, 3)).astype(np.float32)
    m = np.zeros((24, 24), np.float32)
    m[8:14, 8:14] = 1.0
    files = {"image": str(save_image(tmp_path / "in.png", img)), "mask": str(save_image(tmp_path / "m.png", m))}
    cfg = load_config(PipelineConfig, None, ["inpaint.method=biharmonic", "inpaint.dilation=3"])
    res = run_stage(tmp_path / "run", "inpaint", {"m": 1}, stage_inpaint(cfg, None, files, "biharmonic", None))
    assert res.summary["method"] == "biharmonic" and "weights" not in res.summary
    assert Path(res.files["background"]).is_file()
