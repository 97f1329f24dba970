"""The pipeline end to end: stage caching, the stop before missing weights, and a full run with
tiny random model folders (plumbing, not quality)."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sculptjax.errors import MissingWeightsError
from sculptjax.pipeline.enhance_models import EnhanceCache
from sculptjax.pipeline.sculpt import load_pipeline_config, sculpt
from sculptjax.pipeline.stages import read_stage_log
from sculptjax.sweep.cases import load_case_manifest
from tests.models.fast_compile import XLA_PIPELINES

pytestmark = pytest.mark.heavy  # collected first (tests/conftest.py)

TESTS = Path(__file__).resolve().parents[1]


def _load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def cases(builtin_cases):
    return {c.category: c for c in load_case_manifest(builtin_cases)}


@pytest.fixture(scope="module", params=XLA_PIPELINES)
def enhance_cache(request):
    """One EnhanceCache for the module: the tiny models are loaded and their one-setting program
    compiled once, by the first enhanced run; later runs with other traced knobs reuse both. Its
    programs compile under XLA:CPU's cheap pipeline in `make test` (less compile time for these
    plumbing checks) and under the default one in `make test-slow`."""
    return EnhanceCache(compiler_options=request.param)


def _run(case, run_dir, overrides, cache=None):
    cfg = load_pipeline_config(None, overrides)
    return sculpt(case.image, class_name=case.class_name, edit=case.edit, cfg=cfg, run_dir=run_dir,
                  mask=case.mask, mesh=case.mesh, skeleton=case.skeleton, background=case.background,
                  category=case.category, enhance_cache=cache)


def _last_run(log, stages):
    return {line.split()[1]: line.split()[0] for line in log[-stages:]}


def test_stops_before_enhance_without_weights_and_keeps_outputs(cases, tmp_path):
    with pytest.raises(MissingWeightsError, match="stable-diffusion-xl-base-1.0"):
        _run(cases["rotation"], tmp_path, [])
    man = json.loads((tmp_path / "manifest.json").read_text())
    assert "stable-diffusion-xl-base-1.0" in man["stopped"]
    assert set(man["stages"]) == {"mask", "recenter", "reconstruct", "edit", "inpaint", "render"}
    assert (tmp_path / "render" / "coarse.png").is_file() and (tmp_path / "render" / "depth.exr").is_file()
    assert (tmp_path / "sheet.png").is_file()


def test_rerun_is_cached_and_a_changed_edit_reruns_downstream(cases, tmp_path):
    ov = ["enhance.method=coarse", "evaluate.enabled=false"]
    # the case of the test before: its render program is compiled already
    _run(cases["rotation"], tmp_path, ov)
    _run(cases["rotation"], tmp_path, ov)
    log = read_stage_log(tmp_path)
    assert all(s == "cached" for s in _last_run(log, 7).values())
    coarse = tmp_path / "render" / "coarse.png"
    enhanced = tmp_path / "enhance" / "enhanced.png"
    assert coarse.read_bytes() == enhanced.read_bytes()  # 'coarse' is Table 1's coarse-rendering row
    # A different render shading changes the render and everything after it, nothing before.
    _run(cases["rotation"], tmp_path, ov + ["render.shading=albedo"])
    last = _last_run(read_stage_log(tmp_path), 7)
    assert [last[s] for s in ("mask", "recenter", "reconstruct", "edit", "inpaint")] == ["cached"] * 5
    assert last["render"] == "ran" and last["enhance"] == "ran"


@pytest.fixture(scope="module")
def tiny_weights(tmp_path_factory):
    """DIR/stable-diffusion-xl-base-1.0 (tiny SDXL pipeline) and DIR/controlnet-depth-sdxl-1.0, random,
    saved by diffusers.

    The UNet is the loader tests' tiny one with one layer per block: the runs test plumbing, and each
    layer costs compile time in every enhancement program (the inversion, PnP and ControlNet all
    trace it); the injection sites (up_blocks.0 resnets, up_blocks attn1) are still there."""
    from diffusers import ControlNetModel, UNet2DConditionModel

    root = tmp_path_factory.mktemp("weights")
    loader = _load("_tiny_sdxl_builder", TESTS / "models" / "test_pipeline_loader.py")
    pipe = loader.build_tiny_sdxl(root / "stable-diffusion-xl-base-1.0")
    unet = UNet2DConditionModel.from_config({**pipe.unet.config, "layers_per_block": 1,
                                              "transformer_layers_per_block": 1})
    unet.save_pretrained(root / "stable-diffusion-xl-base-1.0" / "unet")
    # the tiny VAE downsamples by 2, so the condition embedding must too (two levels: one stride-2 conv)
    cn = ControlNetModel.from_unet(unet, conditioning_embedding_out_channels=(8, 16))
    cn.save_pretrained(root / "controlnet-depth-sdxl-1.0")
    return root


def test_full_pipeline_with_tiny_models_and_tau_change_reruns_only_enhancement(cases, tiny_weights, tiny_folders,
                                                                               enhance_cache, tmp_path):
    w, metric = tiny_weights, tiny_folders[0]  # the metric models of the session (tests/conftest.py)
    ov = [f"enhance.weights={w}", "enhance.size=32", "enhance.params.num_inference_steps=4",
          "enhance.params.use_refiner=false", "enhance.params.mask_dilation=3",
          f"evaluate.dino={metric['dino']}", f"evaluate.clip={metric['clip']}", f"evaluate.midas={metric['midas']}"]
    res = _run(cases["pose"], tmp_path, ov, enhance_cache)
    assert set(res.metrics) == {"dino", "clip_i", "d_rmse"}
    assert all(np.isfinite(v) for v in res.metrics.values())
    assert -1.0 <= res.metrics["dino"] <= 1.0 and res.metrics["d_rmse"] >= 0.0
    first = _last_run(read_stage_log(tmp_path), 8)
    assert set(first.values()) == {"ran"}
    enhanced = (tmp_path / "enhance" / "enhanced.png").read_bytes()
    _run(cases["pose"], tmp_path, ov + ["enhance.params.tau_f=0.6"], enhance_cache)  # tau_f is traced: no recompile
    second = _last_run(read_stage_log(tmp_path), 8)
    before = ("mask", "recenter", "reconstruct", "edit", "inpaint", "render")
    assert [second[s] for s in before] == ["cached"] * len(before)
    assert second["enhance"] == "ran"  # the evaluation follows the new enhanced image
    assert (tmp_path / "enhance" / "enhanced.png").read_bytes() != enhanced
    assert (tmp_path / "sheet.png").is_file()
    import csv

    rows = list(csv.DictReader(open(tmp_path / "metrics.csv")))
    assert rows[0]["method"] == "ours" and float(rows[0]["dino"]) == pytest.approx(_run_metrics(tmp_path)["dino"])
    stages = list(csv.DictReader(open(tmp_path / "stages.csv")))
    assert [r["stage"] for r in stages][-2:] == ["enhance", "evaluate"]
    assert list((tmp_path / "tensorboard" / "metrics").iterdir())  # tensorboardX is a test extra


def _run_metrics(run_dir):
    return json.loads((run_dir / "evaluate" / "metrics.json").read_text())


def test_sweep_over_traced_knobs_is_one_vmapped_enhancement(cases, tiny_weights, enhance_cache, tmp_path,
                                                            monkeypatch):
    """A tau grid runs as one enhance_photo_grid call whose images equal separate runs', and a plain
    re-run of a grouped run finds its enhance stage cached (the same hash)."""
    import importlib

    import yaml

    from sculptjax.pipeline.group import sculpt_group
    from sculptjax.sweep import load_sweep, run_sweep, save_case_manifest

    EP = importlib.import_module("sculptjax.pipeline.enhance_images")
    w = tiny_weights
    ov = [f"enhance.weights={w}", "enhance.size=32", "enhance.params.num_inference_steps=4",
          "enhance.params.use_refiner=false", "enhance.params.mask_dilation=3", "evaluate.enabled=false"]
    manifest = save_case_manifest([cases["rotation"]], tmp_path / "one.yaml")
    sweep = {"name": "taus", "cases": str(manifest), "overrides": ov, "run_root": str(tmp_path / "runs"),
             "runs": [{"method": "coarse", "overrides": ["enhance.method=coarse"]},
                      {"method": "a", "overrides": ["enhance.params.tau_f=0.0"]},
                      {"method": "b", "overrides": ["enhance.params.tau_f=0.6", "enhance.params.guidance_scale=2"]}]}
    (tmp_path / "sweep.yaml").write_text(yaml.safe_dump(sweep))
    calls = []
    real = EP.enhance_photo_grid
    monkeypatch.setattr(EP, "enhance_photo_grid", lambda *a, **k: calls.append(k["knobs"]) or real(*a, **k))
    results = run_sweep(load_sweep(tmp_path / "sweep.yaml"))
    assert [r["status"] for r in results] == ["ok"] * 3, [r["error"] for r in results]
    assert len(calls) == 1  # the coarse row is not in the group
    assert calls[0]["tau_f"] == [0.0, 0.6] and calls[0]["guidance_scale"] == [5.0, 2.0]
    grouped = [r for r in results if r["method"] != "coarse"]
    images = []
    for k, r in enumerate(grouped):
        d = tmp_path / "runs" / r["run_id"]
        rec = json.loads((d / "enhance" / "stage.json").read_text())
        assert rec["summary"]["grouped"] and Path(rec["files"]["enhanced"]).parent == d / "enhance"
        a = np.asarray(Image.open(d / "enhance" / "enhanced.png"), np.float32)
        images.append(a)
        if k == 1:  # the run away from the defaults, on its own (the cache's batch-1 program)
            separate = tmp_path / "separate" / r["run_id"]
            _run(cases["rotation"], separate, list(r["overrides"]), enhance_cache)
            b = np.asarray(Image.open(separate / "enhance" / "enhanced.png"), np.float32)
            assert np.abs(a - b).max() <= 1.0  # vmapped matmuls round differently: one 8-bit level at most
        _run(cases["rotation"], d, list(r["overrides"]))
        assert _last_run(read_stage_log(d), 7)["enhance"] == "cached"
    assert np.abs(images[0] - images[1]).max() > 1.0  # the knobs matter
    with pytest.raises(ValueError, match="more than the traced knobs"):
        sculpt_group(cases["rotation"].to_dict(), [ov, ov + ["enhance.params.num_inference_steps=3"]], None,
                     [tmp_path / "g0", tmp_path / "g1"])


def test_sculpt_shows_the_plan_before_its_first_stage_and_one_line_when_the_device_has_less(cases, tmp_path,
                                                                                            monkeypatch):
    """The device reports 4 GiB (as a GPU's ``memory_stats()["bytes_limit"]``) and the run's plan
    peaks at 8: sculpt prints the planned peak, then one warning line, then runs its stages."""
    import io

    from rich.console import Console

    import sculptjax.pipeline.plan_stages as plan_stages
    import sculptjax.pipeline.run_plan as run_plan
    from sculptjax.pipeline.memory_plan import StagePlan

    big = StagePlan("segment/sam-vit-base", "fp32", 2 ** 30, 2 ** 30, 0, 7 * 2 ** 30, 0, 8 * 2 ** 30, 1.0)
    asked = []
    monkeypatch.setattr(run_plan, "device_bytes_limit", lambda device: 4 * 2 ** 30)
    monkeypatch.setattr(plan_stages, "plan_flow", lambda cfg, prec, size, only: asked.append(only) or [big])
    case = cases["rotation"]
    console = Console(file=io.StringIO(), width=300)
    cfg = load_pipeline_config(None, ["stop_after=mask", "mask.method=sam", f"mask.weights={tmp_path / 'no-sam'}"])
    with pytest.raises(MissingWeightsError):  # the mask stage then finds no SAM folder
        sculpt(case.image, class_name=case.class_name, edit=case.edit, cfg=cfg, run_dir=tmp_path / "run",
               console=console, mask=case.mask, mesh=case.mesh, category=case.category, memory_plan="on")
    lines = console.file.getvalue().splitlines()
    assert asked == [["segment"]]
    plan_at = next(i for i, ln in enumerate(lines) if "memory plan" in ln)
    assert "peak 8.0 GiB (segment/sam-vit-base" in lines[plan_at] and "4.0 GiB" in lines[plan_at]
    warnings = [ln for ln in lines if "warning" in ln]
    assert len(warnings) == 1 and "segment/sam-vit-base 8.0" in warnings[0]
    assert lines.index(warnings[0]) == plan_at + 1
    assert not any(ln.strip().startswith(("mask ", "recenter ")) for ln in lines[:plan_at])
