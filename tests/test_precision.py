"""The numerics policy module: resolving the option, casting trees, the VAE's upcast, loaders'
dtype names, and the pipeline's per-stage precisions (hash and manifest)."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from sculptjax.errors import ConfigError
from sculptjax.pipeline.config import PipelineConfig, resolve_stage_precisions, stage_precision, stage_precisions
from sculptjax.precision import (FP32, PRECISION_NAMES, Precision, cast_floating, floating_dtype, param_dtype_of,
                                 resolve_precision, to_float32, vae_precision)


def test_resolve_auto_by_backend_and_names():
    assert resolve_precision("auto", "cpu") == FP32
    assert resolve_precision("auto", "gpu").name == resolve_precision("AUTO", "tpu").name == "bf16"
    assert resolve_precision("fp16").param_dtype == jnp.float16
    assert resolve_precision(Precision("bf16")).compute_dtype == jnp.bfloat16
    with pytest.raises(ConfigError, match="fp8"):
        resolve_precision("fp8")
    with pytest.raises(ConfigError):
        Precision("auto")  # a resolved precision is never 'auto'


def test_cast_floating_keeps_integers_and_structure():
    tree = {"w": jnp.ones((2, 3)), "ids": jnp.arange(3), "nested": [jnp.zeros(2, jnp.float16), np.float64(1.5)]}
    out = cast_floating(tree, jnp.bfloat16)
    assert out["w"].dtype == out["nested"][0].dtype == jnp.bfloat16
    assert out["ids"].dtype == jnp.int32
    assert to_float32(out)["w"].dtype == jnp.float32
    assert floating_dtype(out) == jnp.bfloat16
    assert floating_dtype({"ids": jnp.arange(2)}) == jnp.float32


def test_vae_upcast_only_under_fp16_and_loader_dtype_names():
    assert vae_precision("fp16") == FP32
    assert vae_precision("fp16", force_upcast=False).name == "fp16"
    assert vae_precision("bf16").name == "bf16"  # bf16 has float32's range
    assert param_dtype_of("bf16") == jnp.bfloat16
    assert param_dtype_of(jnp.float16) == jnp.float16
    assert param_dtype_of(Precision("fp32")) == jnp.float32


def test_stage_precisions_resolve_inherit_and_keep_metrics_fp32():
    cfg = PipelineConfig(precision="bf16")
    cfg.enhance.precision = "fp16"
    got = stage_precisions(resolve_stage_precisions(cfg, "gpu"))
    assert got == {"mask": "bf16", "reconstruct": "bf16", "inpaint": "bf16", "enhance": "fp16", "evaluate": "fp32"}
    assert stage_precisions(resolve_stage_precisions(PipelineConfig(), "cpu"))["enhance"] == "fp32"
    assert stage_precisions(resolve_stage_precisions(PipelineConfig(), "gpu"))["reconstruct"] == "bf16"
    assert stage_precision(cfg, "enhance") == "fp16"
    assert cfg.enhance.precision == "fp16" and cfg.mask.precision is None  # resolving copies
    bad = PipelineConfig()
    bad.mask.precision = "half"
    with pytest.raises(ConfigError, match="mask.precision"):
        resolve_stage_precisions(bad)
    assert set(PRECISION_NAMES) == {"auto", "fp32", "bf16", "fp16"}


def test_precision_is_in_the_stage_hash_and_the_manifest(builtin_cases, tmp_path):
    from sculptjax.pipeline.sculpt import load_pipeline_config, sculpt
    from sculptjax.pipeline.stages import read_stage_log
    from sculptjax.sweep.cases import load_case_manifest

    case = load_case_manifest(builtin_cases)[0]

    def run(*overrides):
        cfg = load_pipeline_config(None, ["stop_after=mask", *overrides])
        return sculpt(case.image, class_name=case.class_name, edit=case.edit, cfg=cfg, run_dir=tmp_path,
                      mask=case.mask, mesh=case.mesh, category=case.category)

    run()
    run("precision=fp32")  # 'auto' is fp32 on this CPU: the same stage
    run("precision=bf16")
    log = [line.split()[:2] for line in read_stage_log(tmp_path)]
    assert [s for s, name in log if name == "mask"] == ["ran", "cached", "ran"]
    man = json.loads((tmp_path / "manifest.json").read_text())
    assert man["precision"]["mask"] == "bf16" and man["precision"]["evaluate"] == "fp32"
    with pytest.raises(ConfigError, match="enhance.precision"):
        load_pipeline_config(None, ["enhance.precision=int8"])


@pytest.mark.parametrize("command", ["sculpt", "enhance", "reconstruct", "segment", "eval", "sweep"])
def test_cli_precision_option(command, capsys):
    import argparse

    from sculptjax.cli import build_parser

    with pytest.raises(SystemExit) as e:
        build_parser().parse_args([command, "--precision", "fp8"])
    assert e.value.code == 2 and "--precision" in capsys.readouterr().err
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    opt = next(a for a in sub._actions if "--precision" in a.option_strings)
    assert tuple(opt.choices) == PRECISION_NAMES


def test_the_precision_sweep_runs_each_precision_in_its_own_group():
    from pathlib import Path

    from sculptjax.pipeline.group import traced_group_key
    from sculptjax.pipeline.sculpt import load_pipeline_config
    from sculptjax.sweep.spec import load_sweep, override_sets

    spec = load_sweep(Path(__file__).resolve().parents[1] / "configs" / "sweeps" / "precision.yaml")
    sets = [ov for _, ov, _ in override_sets(spec)]
    assert sets == [("precision=fp32",), ("precision=bf16",), ("precision=fp16",)]
    case = {"name": "dog", "image": "dog.png"}
    keys = set()
    for ov in sets:
        cfg = load_pipeline_config(spec.base, [*spec.overrides, *ov])
        got = stage_precisions(resolve_stage_precisions(cfg, "gpu"))
        name = ov[0].split("=")[1]
        assert got == {"mask": name, "reconstruct": name, "inpaint": name, "enhance": name, "evaluate": "fp32"}
        keys.add(traced_group_key(case, spec.base, [*spec.overrides, *ov]))
    assert len(keys) == 3 and None not in keys  # never one vmapped call across precisions
