"""The memory plan against the programs that run: a tiny SDXL enhancement (both text encoders, the
VAE, the base UNet with a depth ControlNet, a refiner) run once on host-resident weights.

* the plan of each program (abstract parameters from the configs) equals XLA's memory analysis of
  the program the enhancement actually ran;
* bf16 plans less than fp32 (the VAE programs);
* a network released by its step holds no live device buffer when the next step runs.
"""

import gc
import importlib.util
from collections import Counter
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from sculptjax.diffusion.enhance import EnhanceConfig
from sculptjax.pipeline.memory_plan import GIB, StagePlan, memory_warning, plan_table, plans_json

pytestmark = pytest.mark.heavy  # one tiny enhancement, compiled and planned: collected first

TESTS = Path(__file__).resolve().parents[1]
S = 16  # image side; the tiny VAE halves it
CFG = EnhanceConfig(class_name="dog", num_inference_steps=4, mask_dilation=3, high_noise_frac=0.5)


def _load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


TS = _load("_plan_tiny_sdxl", TESTS / "diffusion" / "tiny_sdxl.py")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The tiny models (host-resident) and their configs, as ``Architectures`` would give them. The
    UNet has one layer per block (each layer costs compile time in every program that traces it)."""
    from diffusers import ControlNetModel, UNet2DConditionModel

    from sculptjax.io.config_json import read_config_json
    from sculptjax.models.load_unet import load_controlnet
    from sculptjax.models.pipeline import Component, Pipeline, load_pipeline
    from sculptjax.pipeline.enhance_models import host_resident

    root = tmp_path_factory.mktemp("plan") / "base"
    ref = _load("_plan_tiny_pipeline", TESTS / "models" / "test_pipeline_loader.py").build_tiny_sdxl(root)
    torch.manual_seed(1)
    unet = UNet2DConditionModel.from_config({**ref.unet.config, "layers_per_block": 1,
                                              "transformer_layers_per_block": 1})
    unet.save_pretrained(root / "unet")
    cn = ControlNetModel.from_unet(unet, conditioning_embedding_out_channels=(16, 32)).eval()
    cn.save_pretrained(root.parent / "controlnet")
    base = host_resident(load_pipeline(root))
    control = host_resident(Component(*load_controlnet(root.parent / "controlnet")))
    r_module, r_params = TS.tiny_refiner_unet()
    refiner = host_resident(Pipeline(Component(r_module, r_params), None, None, None, None, None, None,
                                     dict(TS.SCHEDULER_CONFIG), {}, root.parent / "refiner"))
    refiner_unet = dict(TS.MICRO_UNET_CONFIG, projection_class_embeddings_input_dim=72)
    configs = {"sdxl-base/unet": read_config_json(root / "unet"), "sdxl-base/vae": read_config_json(root / "vae"),
               "sdxl-base/text_encoder": read_config_json(root / "text_encoder"),
               "sdxl-base/text_encoder_2": read_config_json(root / "text_encoder_2"),
               "sdxl-base/scheduler": read_config_json(root / "scheduler" / "scheduler_config.json"),
               "controlnet-depth": read_config_json(root.parent / "controlnet"),
               "sdxl-refiner/unet": refiner_unet, "sdxl-refiner/scheduler": dict(TS.SCHEDULER_CONFIG)}
    return dict(base=base, controlnet=control, refiner=refiner, arch=configs.__getitem__)


def _signatures(tree):
    return Counter((tuple(a.shape), str(a.dtype)) for a in jax.tree_util.tree_leaves(tree))


def _program_args(tiny):
    """The shapes of the arguments the enhancement passes its two programs (the host trees that
    ``run_enhance_fn`` places): (base program's, refiner program's)."""
    from sculptjax.diffusion.enhance import EnhanceConds
    from sculptjax.pipeline.memory_plan import abstract_tree

    h = S // 2
    cond = lambda n, d, p: {"encoder_hidden_states": jax.ShapeDtypeStruct((1, n, d), jnp.float32),  # noqa: E731
                            "text_embeds": jax.ShapeDtypeStruct((1, p), jnp.float32),
                            "time_ids": jax.ShapeDtypeStruct((1, 6 if d == 64 else 5), jnp.float32)}
    conds = EnhanceConds(cond(77, 64, 32), cond(77, 64, 32), cond(77, 64, 32), cond(5, 32, 32), cond(5, 32, 32))
    f32 = lambda *s: jax.ShapeDtypeStruct(s, jnp.float32)  # noqa: E731
    key = jax.ShapeDtypeStruct((2,), jnp.uint32)
    grid = {k: f32(1) for k in ("tau_f", "tau_A", "guidance_scale", "controlnet_scale")}
    up, cp = abstract_tree(tiny["base"].unet.params), abstract_tree(tiny["controlnet"].params)
    base_args = (up, cp, f32(h, h, 4), f32(h, h, 4), f32(1, S, S, 3), f32(S, S), conds, key, grid)
    refiner_args = (abstract_tree(tiny["refiner"].unet.params), f32(1, h, h, 4), f32(h, h, 4), f32(S, S), conds, key)
    return base_args, refiner_args


@pytest.fixture(scope="module")
def ran(tiny):
    """One enhancement; at the start of each step, the (shape, dtype) of every device array alive
    then and not before the run (other modules on this worker may keep arrays of the same shapes).

    Its two programs are compiled ahead of the run from the arguments' shapes and run as those
    executables (a call with other shapes or shardings fails), so the analysis the plan is compared
    with is the one of the programs that ran, and neither compiles twice."""
    from sculptjax.pipeline.enhance_fn import make_enhance_fn
    from sculptjax.pipeline.enhance_images import enhance_photo

    r = np.random.default_rng(0)
    mask = np.zeros((S, S), np.float32)
    mask[4:12, 5:11] = 1.0
    live = {}

    def alive():
        return Counter((tuple(a.shape), str(a.dtype)) for a in jax.live_arrays())

    def on_program(name):
        live[name] = alive() - before

    fn = make_enhance_fn(tiny["base"], CFG, controlnet=tiny["controlnet"], refiner=tiny["refiner"])
    base_args, refiner_args = _program_args(tiny)
    fn = fn._replace(run=fn.run.lower(*base_args).compile(), refine=fn.refine.lower(*refiner_args).compile())
    gc.collect()
    before = alive()
    out = enhance_photo(tiny["base"], photo=r.random((S, S, 3)).astype(np.float32),
                        coarse=r.random((S, S, 3)).astype(np.float32), control_depth=r.random((S, S)).astype(np.float32),
                        mask=mask, cfg=CFG, controlnet=tiny["controlnet"], refiner=tiny["refiner"],
                        refiner_encode=TS.fake_encoder(1), enhance_fn=fn, on_program=on_program)
    return dict(fn=fn, live=live, image=out.image)


def _analysis(compiled, plan: StagePlan):
    m = compiled.memory_analysis()
    return (m.argument_size_in_bytes, m.output_size_in_bytes, m.temp_size_in_bytes, m.alias_size_in_bytes) == \
        (plan.argument_bytes, plan.output_bytes, plan.temp_bytes, plan.alias_bytes), m


@pytest.fixture(scope="module")
def plans(tiny):
    from sculptjax.pipeline.plan_enhance import plan_enhance_programs
    from sculptjax.precision import Precision

    return {"fp32": plan_enhance_programs(tiny["arch"], Precision("fp32"), CFG, S, tokens=77, refiner_tokens=5)}


def test_plan_equals_the_memory_analysis_of_the_programs_that_ran(tiny, ran, plans):
    from sculptjax.pipeline.memory_plan import tree_nbytes

    base_plan, refiner_plan = plans["fp32"]
    assert (base_plan.stage, refiner_plan.stage) == ("enhance/base", "enhance/refiner")
    fn = ran["fn"]
    base_args, refiner_args = _program_args(tiny)
    same, m = _analysis(fn.run, base_plan)
    assert same, (m, base_plan)
    same, m = _analysis(fn.refine, refiner_plan)
    assert same, (m, refiner_plan)
    up, cp = base_args[:2]
    assert base_plan.params_bytes == tree_nbytes((up, cp)) > 0
    # the peak: every placed argument (read by the program or not), the results and the temporaries
    for plan, args in ((base_plan, base_args), (refiner_plan, refiner_args)):
        assert plan.peak_bytes == (max(plan.argument_bytes, tree_nbytes(args)) + plan.output_bytes + plan.temp_bytes
                                   - plan.alias_bytes)
    assert np.isfinite(ran["image"]).all()


def test_bf16_plans_less_than_fp32(tiny):
    """The VAE programs of the enhancement (the same code path as every plan, on a cheap program).

    The parameters halve; the peak falls. The temporaries need not: XLA:CPU computes bf16
    convolutions and products in float32 on converted copies, so its bf16 temporaries can exceed
    the fp32 ones (docs/precision.md)."""
    from sculptjax.pipeline.plan_enhance import plan_vae
    from sculptjax.precision import Precision

    p32, p16 = (plan_vae(tiny["arch"], Precision(p), S) for p in ("fp32", "bf16"))
    for a, b in zip(p32, p16):
        assert a.stage == b.stage and (a.precision, b.precision) == ("fp32", "bf16")
        assert b.params_bytes * 2 == a.params_bytes > 0
        assert b.peak_bytes < a.peak_bytes


def test_released_networks_hold_no_live_buffer_when_the_next_step_runs(tiny, ran):
    base, control, refiner = tiny["base"], tiny["controlnet"], tiny["refiner"]
    text = _signatures((base.text_encoder.params, base.text_encoder_2.params))
    unet = _signatures((base.unet.params, control.params))
    others = _signatures((refiner.unet.params, base.vae.params))
    text_only = {s for s in text if s not in others and s not in unet}
    unet_only = {s for s in unet if s not in others and s not in text}
    assert len(text_only) > 3 and len(unet_only) > 3
    live = ran["live"]
    assert set(live) == {"prompts", "encode", "base", "refiner", "decode"}
    # the base step holds its networks (the check can fail) but not the text encoders
    assert all(live["base"][s] >= unet[s] for s in unet_only)
    assert not any(live["base"][s] for s in text_only)
    # the refiner step holds neither the base UNet and ControlNet nor the text encoders
    assert not any(live["refiner"][s] for s in unet_only | text_only)
    assert not any(live["decode"][s] for s in unet_only | text_only)


def test_table_json_and_the_device_warning():
    p = StagePlan("enhance/base", "bf16", 2 * 2 ** 30, 3 * 2 ** 30, 2 ** 20, 5 * 2 ** 30, 0,
                  8 * 2 ** 30 + 2 ** 20, 1.0, "x")
    q = p._replace(stage="metrics/dino", peak_bytes=2 ** 30)
    js = plans_json([p, q], backend="cpu")
    assert [s["stage"] for s in js["stages"]] == ["enhance/base", "metrics/dino"]
    assert {"stage", "precision", "params_bytes", "temp_bytes", "peak_bytes"} <= set(js["stages"][0])
    assert "enhance/base" in plan_table([p, q]) and "8.00" in plan_table([p, q])
    assert memory_warning([p, q], None) is None and memory_warning([p, q], 16 * 2 ** 30) is None
    line = memory_warning([p, q], 4 * 2 ** 30)
    assert "enhance/base" in line and "metrics/dino" not in line and "\n" not in line
    assert GIB == 2 ** 30


class _Device:
    """A device that reports 4 GiB (``memory_stats`` as a GPU's), or no limit (``limit=None``)."""

    platform, device_kind = "gpu", "Test GPU"

    def __init__(self, limit=4 * 2 ** 30):
        self.limit = limit

    def memory_stats(self):
        return None if self.limit is None else {"bytes_limit": self.limit, "bytes_in_use": 0}


def test_sculpt_shows_the_planned_peak_and_one_line_when_the_device_has_less(tmp_path):
    import io

    from rich.console import Console

    from sculptjax.pipeline.config import PipelineConfig
    from sculptjax.pipeline.run_plan import run_plan_groups, show_memory_plan

    big = StagePlan("enhance/base", "bf16", 2 ** 30, 2 ** 30, 0, 7 * 2 ** 30, 0, 8 * 2 ** 30, 1.0)
    small = big._replace(stage="metrics/dino", peak_bytes=2 ** 30)
    calls = []

    def planner(cfg, precision, size, only):
        calls.append((precision.name, tuple(only)))
        return [big, small]

    cfg = PipelineConfig()
    groups = run_plan_groups(cfg, mesh_given=False)
    assert groups == ["reconstruct", "enhance", "metrics"]
    assert run_plan_groups(cfg, mesh_given=True) == ["enhance", "metrics"]
    assert run_plan_groups(PipelineConfig(stop_after="render"), mesh_given=False) == ["reconstruct"]
    console = Console(file=io.StringIO(), width=300)
    plans = show_memory_plan(cfg, console, tmp_path, groups=groups, device=_Device(), planner=planner)
    assert plans == [big, small] and calls == [("bf16", tuple(groups))]  # auto is bf16 on a GPU
    lines = console.file.getvalue().splitlines()
    assert any("peak 8.0 GiB (enhance/base, bf16)" in ln and "has 4.0 GiB" in ln for ln in lines)
    warnings = [ln for ln in lines if "warning" in ln]
    assert len(warnings) == 1 and "enhance/base" in warnings[0] and "metrics/dino" not in warnings[0]
    # a re-run with the same config and device reads the plan from the run folder
    assert show_memory_plan(cfg, Console(file=io.StringIO()), tmp_path, groups=groups, device=_Device(),
                            planner=planner) == [big, small] and len(calls) == 1
    # enough memory: no warning; no limit reported (the CPU) and 'auto': no plan; 'off': none
    console = Console(file=io.StringIO(), width=300)
    show_memory_plan(cfg, console, tmp_path, groups=groups, device=_Device(16 * 2 ** 30), planner=planner)
    assert "warning" not in console.file.getvalue()
    assert show_memory_plan(cfg, console, tmp_path / "b", groups=groups, device=_Device(None), planner=planner) is None
    assert show_memory_plan(cfg, console, tmp_path, groups=groups, when="off", device=_Device(), planner=planner) is None
    assert len(calls) == 1


def _scan_of_products(ws, x):
    def body(x, _):
        for w in ws:
            x = jnp.tanh(x @ w)
        return x, None

    return jax.lax.scan(body, x, None, length=3)[0]


def test_reduced_precision_plans_on_the_cpu_hold_no_float32_copies_of_the_weights():
    """XLA:CPU converts bf16 weights to float32 for its products; compiled as it runs, the loop's
    invariant code motion hoists those copies out of the loop (a float32 copy of every weight). The
    plan of a bf16 program keeps them in the loop, as an accelerator's program has none."""
    from sculptjax.pipeline.memory_plan import plan_compiler_options, plan_program

    ws = [jax.ShapeDtypeStruct((256, 256), jnp.bfloat16) for _ in range(6)]
    args = (ws, jax.ShapeDtypeStruct((8, 256), jnp.bfloat16))
    fn = jax.jit(_scan_of_products)
    hoisted = plan_program("loop", fn, args, params=ws, precision="bf16", compiler_options=None)
    planned = plan_program("loop", fn, args, params=ws, precision="bf16")
    weights = 6 * 256 * 256
    assert hoisted.temp_bytes >= 4 * weights  # the CPU's own program: float32 copies of all six
    assert planned.temp_bytes < 4 * weights // 3 and planned.argument_bytes == hoisted.argument_bytes
    assert plan_compiler_options("fp32", "cpu") is None and plan_compiler_options("bf16", "gpu") is None
    assert plan_compiler_options("fp16", "cpu") is not None


def _tiny_flow_arch(tiny):
    """Every network ``plan_flow`` plans, as a tiny config dict: the SDXL ones of ``tiny``, a tiny
    Zero-1-to-3 UNet (8 input channels) and VAE, SAM, DINO, CLIP vision and MiDaS."""
    from diffusers import AutoencoderKL, UNet2DConditionModel
    from transformers import CLIPVisionConfig, DPTConfig, ViTConfig

    from tests.models.sam_folder import tiny_sam_config

    z_unet = UNet2DConditionModel(sample_size=8, in_channels=8, out_channels=4, block_out_channels=(32, 64),
                                  layers_per_block=1, down_block_types=("CrossAttnDownBlock2D", "DownBlock2D"),
                                  up_block_types=("UpBlock2D", "CrossAttnUpBlock2D"), cross_attention_dim=32,
                                  attention_head_dim=4, norm_num_groups=8)
    z_vae = AutoencoderKL(in_channels=3, out_channels=3, down_block_types=("DownEncoderBlock2D",) * 4,
                          up_block_types=("UpDecoderBlock2D",) * 4, block_out_channels=(8, 16, 16, 16),
                          layers_per_block=1, latent_channels=4, norm_num_groups=8, sample_size=32)
    vit = dict(hidden_size=32, num_hidden_layers=2, num_attention_heads=4, intermediate_size=37, image_size=32,
               patch_size=8)
    sam = tiny_sam_config().to_dict()
    small = {"zero123/unet": dict(z_unet.config), "zero123/vae": dict(z_vae.config), "sam-vit-base": sam,
             "sam-vit-huge": sam, "dino": ViTConfig(**vit).to_dict(),
             "clip": CLIPVisionConfig(**vit, projection_dim=16).to_dict(),
             "midas": DPTConfig(**dict(vit, num_hidden_layers=4), backbone_out_indices=[0, 1, 2, 3],
                                neck_hidden_sizes=[8, 16, 24, 32], fusion_hidden_size=16).to_dict()}
    return lambda name: small[name] if name in small else tiny["arch"](name)


def _small_flow_config():
    """The pipeline's defaults with a small reconstruction (the official phases, few samples and
    rays: a short compile); its phases have equal shapes, so one program plans all three."""
    from sculptjax.pipeline.config import PipelineConfig

    cfg = PipelineConfig()
    cfg.reconstruct.overrides = ["num_samples=8", "chunk=64", "reference.resolutions=[16,16,16]",
                                 "random_views.resolutions=[8,8,8]", "random_views.batch_sizes=[1,1,1]",
                                 "guidance.resolution=64", "field.log2_hashmap_size=8", "field.n_levels=2"]
    return cfg


@pytest.mark.slow  # twenty programs compiled; its twin below hands them to a recording planner
def test_the_flow_plan_names_every_stage_in_its_json(tiny):
    """``plan_flow`` over every group (what ``sculptjax plan --json`` writes): the stage names say
    which part of the flow each plan is, and every plan carries the schema's fields."""
    import json

    from sculptjax.pipeline.plan_stages import PLAN_GROUPS, plan_flow

    seen = []
    plans = plan_flow(_small_flow_config(), "fp32", 64, arch=_tiny_flow_arch(tiny), grid=2, progress=seen.append)
    js = json.loads(json.dumps(plans_json(plans, backend="cpu", size=64)))
    names = [s["stage"] for s in js["stages"]]
    for word in ("reconstruct", "dreambooth", "enhance", "refiner", "segment", "metrics"):
        assert any(word in n for n in names), (word, names)
    assert names[:3] == ["reconstruct/phase0", "reconstruct/phase1", "reconstruct/phase2"]
    # one program of equal shapes planned once: the same figures under each name, one compile
    figures = lambda p: p._replace(stage="", what="", compile_s=0.0)  # noqa: E731
    assert figures(plans[0]) == figures(plans[1]) == figures(plans[2])
    assert plans[0].compile_s > 0 and plans[1].compile_s == plans[2].compile_s == 0.0
    assert plans[1].what.startswith("SDS step from step 400") and plans[2].what.startswith("SDS step from step 800")
    sam = {p.stage: p for p in plans}
    assert figures(sam["segment/sam-vit-base"]) == figures(sam["segment/sam-vit-huge"])  # one tiny config for both
    assert {"enhance/base", "enhance/refiner", "enhance/base-grid2", "enhance/refiner-grid2",
            "segment/sam-vit-base", "metrics/clip"} <= set(names)
    assert len(set(names)) == len(names) == len(plans)
    for s in js["stages"]:
        assert {"stage", "precision", "params_bytes", "temp_bytes", "peak_bytes", "argument_bytes",
                "output_bytes", "alias_bytes"} <= set(s)
        assert s["peak_bytes"] >= max(s["params_bytes"], s["argument_bytes"] - s["alias_bytes"]) > 0
    assert {p.precision for p in plans if p.stage.startswith("metrics/")} == {"fp32"}
    assert sum(line.startswith("planning") for line in seen) == len(PLAN_GROUPS) + 3  # enhance: 4 jobs
    # the grid of 2 holds more than one setting: its base program's temporaries grow
    base = {p.stage: p for p in plans}
    assert base["enhance/base-grid2"].temp_bytes > base["enhance/base"].temp_bytes


def test_the_flow_hands_each_stage_program_to_the_planner_once(tiny, monkeypatch):
    """The fast twin of the flow plan's test: ``plan_flow`` over every group at the same sizes,
    with the planner recording the programs instead of compiling them. Each stage's jitted program
    reaches the planner once, on abstract arguments of its precision; equal shapes plan once under
    three names; the grid's programs take K=2 knob settings; the progress lines and the JSON."""
    import json

    from sculptjax.pipeline import plan_enhance, plan_stages
    from sculptjax.pipeline.memory_plan import tree_nbytes

    asked = []

    def planner(stage, jitted, args, *, params, precision, what="", compiler_options="auto"):
        assert callable(getattr(jitted, "lower", None)), stage  # a jax.jit program, as the planner lowers it
        leaves = jax.tree_util.tree_leaves(args)  # abstract arrays (and static modules): nothing placed
        assert any(isinstance(a, jax.ShapeDtypeStruct) for a in leaves), stage
        assert not any(isinstance(a, (jax.Array, np.ndarray)) for a in leaves), stage
        floats = {a.dtype for a in jax.tree_util.tree_leaves(params) if jnp.issubdtype(a.dtype, jnp.floating)}
        assert floats == {jnp.dtype(jnp.float32)}, (stage, floats)  # fp32 planned: fp32 weights
        asked.append((stage, args))
        n = tree_nbytes(args)
        return StagePlan(stage, precision, tree_nbytes(params), n, 1, len(asked), 0, n + len(asked), 1.0, what)

    for mod in (plan_stages, plan_enhance):
        monkeypatch.setattr(mod, "plan_program", planner)
    seen = []
    plans = plan_stages.plan_flow(_small_flow_config(), "fp32", 64, arch=_tiny_flow_arch(tiny), grid=2,
                                  progress=seen.append)
    names = [p.stage for p in plans]
    assert names[:3] == ["reconstruct/phase0", "reconstruct/phase1", "reconstruct/phase2"]
    assert [s for s, _ in asked].count("reconstruct/phase0") == 1 and "reconstruct/phase1" not in dict(asked)
    assert plans[0].compile_s == 1.0 and plans[1].compile_s == plans[2].compile_s == 0.0
    assert plans[1].what.startswith("SDS step from step 400") and plans[2].what.startswith("SDS step from step 800")
    assert "segment/sam-vit-huge" not in dict(asked)  # one tiny SAM config for both: planned once
    assert {"dreambooth/step", "enhance/prompts", "enhance/vae-encode", "enhance/vae-decode", "enhance/base",
            "enhance/refiner", "enhance/base-grid2", "enhance/refiner-grid2", "segment/sam-vit-base",
            "segment/sam-vit-huge", "metrics/dino", "metrics/clip"} <= set(names), names
    assert len(set(names)) == len(names) and [s for s, _ in asked] == [n for n in names if n in dict(asked)]
    knobs = {s: a[-1] for s, a in asked if s.startswith("enhance/base")}
    assert {k: v.shape for k, v in knobs["enhance/base-grid2"].items()} == {k: (2,) for k in knobs["enhance/base"]}
    assert all(v.shape == (1,) for v in knobs["enhance/base"].values())
    assert sum(line.startswith("planning") for line in seen) == len(plan_stages.PLAN_GROUPS) + 3
    assert sum(line.startswith("  ") for line in seen) == len(plans)
    js = json.loads(json.dumps(plans_json(plans, backend="cpu", size=64)))
    assert [s["stage"] for s in js["stages"]] == names and js["size"] == 64


def test_reconstruct_phases_of_other_shapes_are_planned_each(tiny, monkeypatch):
    """The official phases (128/256/512² references, 4x64² / 2x128² / 1x256² views) are three
    programs: each is compiled (here: handed to the planner) under its own name."""
    from sculptjax.nerf.config import ReconstructConfig
    from sculptjax.pipeline import plan_stages
    from sculptjax.precision import Precision

    asked = []

    def planner(stage, jitted, args, **kw):
        asked.append((stage, args[1]["rgb"].shape))
        return StagePlan(stage, kw["precision"], 1, 1, 1, len(asked), 0, 3, 1.0, kw["what"])

    monkeypatch.setattr(plan_stages, "plan_program", planner)
    plans = plan_stages.plan_reconstruct(_tiny_flow_arch(tiny), Precision("fp32"), ReconstructConfig())
    assert asked == [("reconstruct/phase0", (128, 128, 3)), ("reconstruct/phase1", (256, 256, 3)),
                     ("reconstruct/phase2", (512, 512, 3))]
    assert [p.temp_bytes for p in plans] == [1, 2, 3]
    same = ReconstructConfig()
    same.reference.resolutions, same.random_views.resolutions, same.random_views.batch_sizes = [64] * 3, [32] * 3, [2] * 3
    asked.clear()
    plans = plan_stages.plan_reconstruct(_tiny_flow_arch(tiny), Precision("fp32"), same)
    assert [s for s, _ in asked] == ["reconstruct/phase0"]
    assert [p.stage for p in plans] == ["reconstruct/phase0", "reconstruct/phase1", "reconstruct/phase2"]
    assert [p.temp_bytes for p in plans] == [1, 1, 1] and [p.compile_s for p in plans] == [1.0, 0.0, 0.0]
