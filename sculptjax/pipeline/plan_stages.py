"""The memory plan of the whole flow: every stage's own program at the official sizes.

``plan_flow(cfg, precision, size)`` plans, in the order the flow runs them:

    reconstruct/phase<i>   one Zero-1-to-3 SDS training step of each phase of the reconstruct
                           config (field, 512-sample chunked rendering, losses, guidance UNet + VAE
                           encoder, Adam)
    dreambooth/step        one DreamBooth LoRA step on the SDXL base UNet (remat)
    enhance/prompts        both SDXL text encoders (encoded once, released before sampling)
    enhance/vae-encode     the VAE encoder at ``size``²
    enhance/base[-grid4]   inversion + PnP sampling with the depth ControlNet, 1 and 4 settings
    enhance/refiner[...]   the refiner's own program after the base program's
    enhance/vae-decode     the VAE decoder at ``size``²
    segment/sam-vit-*      the SAM image encoder and mask decoder at 1024² (ViT-B and ViT-H)
    metrics/dino|clip|midas the metrics networks (float32 by default)

Architectures come from the model folders the config names when they are on this machine (their
``config.json``), else from the official configs shipped in ``sculptjax.model_configs``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

import jax
import jax.numpy as jnp

from sculptjax.errors import ConfigError, MissingWeightsError
from sculptjax.pipeline.memory_plan import StagePlan, abstract_params, abstract_tree, plan_program
from sculptjax.precision import FP32, Precision, to_float32

__all__ = ["PLAN_GROUPS", "Architectures", "plan_flow", "plan_reconstruct", "plan_segment", "plan_metrics"]

PLAN_GROUPS = ("reconstruct", "dreambooth", "enhance", "segment", "metrics")
"""The groups of stages ``plan_flow`` can plan (``only=``)."""

_F32 = jnp.float32


def _sds(shape, dtype=_F32):
    return jax.ShapeDtypeStruct(tuple(shape), jnp.dtype(dtype))


class Architectures:
    """Config dicts of the flow's networks by ``sculptjax.model_configs`` name: the model folder's
    own ``config.json`` where ``folders`` maps the name to a folder holding one, else the official
    config. ``sources[name]`` records which was used."""

    def __init__(self, folders: Optional[Dict[str, Path]] = None):
        self.folders = dict(folders or {})
        self.sources: Dict[str, str] = {}

    @classmethod
    def of_pipeline(cls, cfg) -> "Architectures":
        """The folders a ``PipelineConfig`` names that exist here (weights are never read)."""
        from sculptjax.pipeline.enhance_models import SDXL_FOLDERS

        folders: Dict[str, Path] = {}
        root = Path(cfg.enhance.weights) if cfg.enhance.weights else None
        if root is not None:
            for key, comps in (("base", ("unet", "vae", "text_encoder", "text_encoder_2", "scheduler")),
                               ("refiner", ("unet", "scheduler"))):
                for comp in comps:
                    folders[f"sdxl-{key}/{comp}"] = root / SDXL_FOLDERS[key][0] / comp
            folders["controlnet-depth"] = root / SDXL_FOLDERS["controlnet"][0]
        for name, repo in (("zero123", cfg.reconstruct.guidance),):
            d = _resolved(repo)
            if d is not None:
                for comp in ("unet", "vae", "image_encoder"):
                    folders[f"{name}/{comp}"] = d / comp
        for name, repo in (("dino", cfg.evaluate.dino), ("clip", cfg.evaluate.clip), ("midas", cfg.evaluate.midas),
                           ("sam-vit-base", cfg.mask.weights)):
            d = _resolved(repo) if repo else None
            if d is not None:
                folders[name] = d
        return cls(folders)

    def __call__(self, name: str) -> dict:
        from sculptjax.io.config_json import read_config_json
        from sculptjax.model_configs import official_config

        folder = self.folders.get(name)
        for f in ((folder / "config.json", folder / "scheduler_config.json") if folder is not None else ()):
            if f.is_file():
                self.sources[name] = str(f)
                return read_config_json(f, f"{name} config")
        self.sources[name] = "official"
        return official_config("sdxl-base/scheduler" if name == "sdxl-refiner/scheduler" else name)


def _resolved(repo) -> Optional[Path]:
    from sculptjax.io.weights import resolve_model_dir

    try:
        return resolve_model_dir(str(repo))
    except MissingWeightsError:
        return None


def _module_with_dtype(cls, cfg, precision: Precision):
    """``cls(cfg, dtype=...)`` where the network takes a dtype, else ``cls(cfg)``: such a network
    (SAM, the metrics' ViT, CLIP vision and DPT) computes in its parameters' dtype."""
    names = {f.name for f in dataclasses.fields(cls)}
    if "dtype" in names:
        return cls(cfg, dtype=precision.compute_dtype)
    return cls(cfg)


def plan_reconstruct(arch: Callable[[str], dict], precision: Precision, rcfg=None) -> List[StagePlan]:
    """One training step of each phase of ``rcfg`` (default: the official zero123 run) with the
    Zero-1-to-3 guidance (UNet and VAE from ``arch``) as the step's traced argument. Phases of
    equal shapes (reference and view resolutions, batch) share one plan, compiled once."""
    from sculptjax.nerf.config import ReconstructConfig
    from sculptjax.nerf.train import init_train_state, make_guided_step, make_optimizer, phases, prepare_reference
    from sculptjax.nerf.zero123 import Zero123Guidance
    from sculptjax.nerf.sds import ddpm_alphas_cumprod
    from sculptjax.pipeline.plan_enhance import abstract_unet, abstract_vae

    rcfg = (rcfg or ReconstructConfig()).validate()
    unet, up = abstract_unet(arch("zero123/unet"), precision)
    vae, vp = abstract_vae(arch("zero123/vae"), precision)
    d = unet.config.cross_attention_dim
    g = rcfg.guidance.resolution // 8
    scalar = _sds(())
    guidance = Zero123Guidance(up, vp, _sds((d + 4, d)), _sds((d,)), _sds((1, 1, d)), _sds((1, g, g, 4)), scalar,
                               scalar, scalar, scalar, abstract_tree(ddpm_alphas_cumprod()), unet, vae,
                               rcfg.guidance.sds_config())
    opt = make_optimizer(rcfg.optim.lr, rcfg.optim.beta1, rcfg.optim.beta2, rcfg.optim.eps)
    state = jax.eval_shape(lambda: init_train_state(jax.random.PRNGKey(0), rcfg.field.field_config(), opt))
    weights = abstract_tree(rcfg.loss.weights().as_arrays())
    plans, planned = [], {}
    for i, ph in enumerate(phases(rcfg)):
        r = ph.ref_resolution
        what = (f"SDS step from step {ph.start}: ref {r}², {ph.batch}x{ph.rand_resolution}² views, "
                f"{rcfg.num_samples} samples, chunks of {rcfg.chunk} rays, Zero-1-to-3 UNet at {g}² latents")
        # the step program depends on the phase's shapes only (not its start): phases of equal
        # shapes run one program, compiled and planned once
        shapes = (r, ph.rand_resolution, ph.batch)
        if shapes in planned:
            plans.append(planned[shapes]._replace(stage=f"reconstruct/phase{i}", what=what, compile_s=0.0))
            continue
        ref = jax.eval_shape(lambda: prepare_reference(jnp.zeros((r, r, 3)), jnp.zeros((r, r)), rcfg, r))
        step = jax.jit(make_guided_step(rcfg, ph, opt))
        planned[shapes] = plan_program(f"reconstruct/phase{i}", step, (state, ref, guidance, weights), params=(up, vp),
                                       precision=precision.name, what=what)
        plans.append(planned[shapes])
    return plans


def plan_segment(arch: Callable[[str], dict], precision: Precision,
                 names: Sequence[str] = ("sam-vit-base", "sam-vit-huge")) -> List[StagePlan]:
    """SAM's image encoder and mask decoder (one box prompt) at its 1024² input; names of equal
    architectures share one plan, compiled once."""
    from sculptjax.models.sam.config import SamConfig
    from sculptjax.models.sam.model import SamModel

    plans, planned = [], {}
    for name in names:
        cfg = SamConfig.from_dict(arch(name))
        what = f"SAM {name[8:]} encoder + decoder, {cfg.vision.image_size}²"
        if cfg in planned:  # another name for the same architecture: the same program
            plans.append(planned[cfg]._replace(stage=f"segment/{name}", what=what, compile_s=0.0))
            continue
        module = _module_with_dtype(SamModel, cfg, precision)
        s, m = cfg.vision.image_size, 4 * cfg.prompt.embedding_size
        args = (_sds((1, s, s, cfg.vision.num_channels)), _sds((1, 1, 2)), _sds((1, 1), jnp.int32), _sds((1, 4)),
                _sds((1, m, m)))
        params = abstract_params(module, *args, dtype=precision.param_dtype)

        def segment(p, x, box, module=module):
            # as ``models.sam.predict`` runs it: the encoder in the parameters' dtype, the prompt
            # encoder and mask decoder in float32 (single-mask output)
            emb = module.apply({"params": p}, x.astype(precision.param_dtype), method=SamModel.image_embeddings)
            return module.apply({"params": to_float32(p)}, to_float32(emb[0]), None, None, box, None, False,
                                method=SamModel.decode)

        planned[cfg] = plan_program(f"segment/{name}", jax.jit(segment), (params, args[0], args[3]), params=params,
                                    precision=precision.name, what=what)
        plans.append(planned[cfg])
    return plans


def plan_metrics(arch: Callable[[str], dict], precision: Precision = FP32, batch: int = 2) -> List[StagePlan]:
    """DINO ViT-S/16 and CLIP ViT-B/32 on ``batch`` images, DPT-Hybrid MiDaS on one, each at its
    config's image size (224², 224², 384²)."""
    from sculptjax.models.clip_vision import CLIPVisionConfig, CLIPVisionModelWithProjection
    from sculptjax.models.dpt import DPTConfig, DPTForDepthEstimation
    from sculptjax.models.vit import ViTConfig, ViTModel

    plans = []
    for name, cls, cfg_cls, b in (("dino", ViTModel, ViTConfig, batch),
                                  ("clip", CLIPVisionModelWithProjection, CLIPVisionConfig, batch),
                                  ("midas", DPTForDepthEstimation, DPTConfig, 1)):
        cfg = cfg_cls.from_dict(arch(name))
        module = _module_with_dtype(cls, cfg, precision)
        size = cfg.image_size  # the metrics' input size (224, 224, 384 for the official models)
        x = _sds((b, size, size, 3))
        params = abstract_params(module, jnp.zeros((1, size, size, 3), precision.param_dtype),
                                 dtype=precision.param_dtype)
        fn = jax.jit(lambda p, x, module=module: module.apply({"params": p}, x.astype(precision.param_dtype)))
        plans.append(plan_program(f"metrics/{name}", fn, (params, x), params=params, precision=precision.name,
                                  what=f"{name} forward, {b} x {size}²"))
    return plans


def plan_flow(cfg=None, precision="auto", size: Optional[int] = None, *, only: Optional[Sequence[str]] = None,
              arch: Optional[Callable[[str], dict]] = None, grid: int = 4,
              progress: Optional[Callable[[str], None]] = None) -> List[StagePlan]:
    """The StagePlans of the flow of ``cfg`` (a ``PipelineConfig``; default its defaults) in
    ``precision`` at enhancement size ``size`` (default ``cfg.enhance.size``); ``only``: groups of
    ``PLAN_GROUPS``; ``grid``: the knob grid planned beside one setting (1: none); ``progress(line)``
    is called before and after each stage is compiled."""
    from sculptjax.config import load_config
    from sculptjax.nerf.config import ReconstructConfig
    from sculptjax.pipeline.config import PipelineConfig
    from sculptjax.pipeline.enhance_stage import enhance_params
    from sculptjax.pipeline.plan_enhance import plan_dreambooth, plan_enhance_programs, plan_prompts, plan_vae
    from sculptjax.precision import resolve_precision

    cfg = cfg or PipelineConfig()
    prec = resolve_precision(precision)
    size = int(size or cfg.enhance.size)
    if size % 64:
        raise ConfigError(f"plan: size={size} must be a multiple of 64 (the SDXL UNet halves the {size // 8}² latent "
                          "three times)")
    groups = tuple(only or PLAN_GROUPS)
    unknown = sorted(set(groups) - set(PLAN_GROUPS))
    if unknown:
        raise ConfigError(f"plan: unknown stage group(s) {unknown}; choose from {', '.join(PLAN_GROUPS)}")
    arch = arch or Architectures.of_pipeline(cfg)
    ecfg = enhance_params(cfg, {"class": "object"})
    say = progress or (lambda line: None)
    jobs = []
    if "reconstruct" in groups:
        rcfg = load_config(ReconstructConfig, cfg.reconstruct.config, cfg.reconstruct.overrides)
        jobs.append(("reconstruct", lambda: plan_reconstruct(arch, prec, rcfg)))
    if "dreambooth" in groups:
        jobs.append(("dreambooth", lambda: [plan_dreambooth(arch, prec, size)]))
    if "enhance" in groups:
        jobs += [("enhance/prompts", lambda: [plan_prompts(arch, prec)]),
                 ("enhance/vae", lambda: plan_vae(arch, prec, size)),
                 ("enhance/base + refiner", lambda: plan_enhance_programs(arch, prec, ecfg, size, 1, cfg.devices))]
        if grid > 1:
            jobs.append((f"enhance/grid{grid}",
                         lambda: plan_enhance_programs(arch, prec, ecfg, size, grid, cfg.devices)))
    if "segment" in groups:
        jobs.append(("segment", lambda: plan_segment(arch, prec)))
    if "metrics" in groups:
        jobs.append(("metrics", lambda: plan_metrics(arch, resolve_precision(cfg.evaluate.precision))))
    plans: List[StagePlan] = []
    for name, job in jobs:
        say(f"planning {name} ({prec.name}) ...")
        for p in job():
            plans.append(p)
            say(f"  {p.stage}: peak {p.peak_bytes / 2 ** 30:.2f} GiB (compiled in {p.compile_s:.0f} s)")
    return plans
