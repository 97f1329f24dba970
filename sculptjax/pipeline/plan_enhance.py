"""Memory plans of the enhancement's programs at their real size: prompts, VAE, base, refiner, LoRA.

Each plan builds the program the stage runs (``make_enhance_fn``'s ``run`` and ``refine``, the VAE
programs of ``enhance_images``, ``train_dreambooth``) for modules made from the architectures'
configs, and compiles it on abstract parameters (``pipeline.memory_plan``). Architectures come from
``arch(name)``: a callable returning the config dict of a network (``plan_stages.Architectures``).

Program sizes (``size`` S, latent side h = S / f, f = 8 the VAE's downsampling): z0 and the background latent (h, h, 4), the
control image (1, S, S, 3), the mask (S, S), 77-token conditioning, the knob grid (K,).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, List

import jax
import jax.numpy as jnp

from sculptjax.diffusion.enhance import EnhanceConds, EnhanceConfig
from sculptjax.pipeline.enhance_fn import TRACED_KNOBS, make_enhance_fn
from sculptjax.pipeline.memory_plan import StagePlan, abstract_params, plan_program
from sculptjax.precision import Precision

__all__ = ["abstract_unet", "abstract_controlnet", "abstract_vae", "abstract_text_encoder", "plan_enhance_programs",
           "plan_prompts", "plan_vae", "plan_dreambooth", "latent_factor"]

_F32 = jnp.float32
_TOKENS = 77


def _sds(shape, dtype=_F32):
    return jax.ShapeDtypeStruct(tuple(shape), jnp.dtype(dtype))


def abstract_unet(config: dict, precision: Precision, remat: bool = False):
    """(UNet2DCondition in the compute dtype, abstract parameters in the parameter dtype)."""
    from sculptjax.models.load_unet import unet_from_config

    module = unet_from_config(config, dtype=precision.compute_dtype, remat=remat)
    x, t, c, a = module.example_inputs((1, 8, 8))
    return module, abstract_params(module, x, t, c, added_cond=a, dtype=precision.param_dtype)


def abstract_controlnet(config: dict, precision: Precision):
    from sculptjax.models.controlnet import ControlNet
    from sculptjax.models.unet_config import UNetConfig

    module = ControlNet(UNetConfig.from_dict(config, controlnet=True), dtype=precision.compute_dtype)
    args, kwargs = module.example_inputs((1, 8, 8))
    return module, abstract_params(module, *args, dtype=precision.param_dtype, **kwargs)


def abstract_vae(config: dict, precision: Precision):
    """(AutoencoderKL, abstract parameters) in the precision the VAE runs in: float32 under fp16
    where its config says ``force_upcast`` (``precision.vae_precision``, as ``load_pipeline``)."""
    from sculptjax.models.vae import AutoencoderKL, VAEConfig
    from sculptjax.precision import vae_precision

    precision = vae_precision(precision, bool(config.get("force_upcast", True)))
    module = AutoencoderKL(VAEConfig.from_dict(config), dtype=precision.compute_dtype)
    return module, abstract_params(module, jnp.zeros((1, 16, 16, 3), _F32), dtype=precision.param_dtype)


def abstract_text_encoder(config: dict, precision: Precision):
    from sculptjax.models.clip_text import CLIPTextConfig, CLIPTextEncoder

    module = CLIPTextEncoder(CLIPTextConfig.from_dict(config), dtype=precision.compute_dtype)
    return module, abstract_params(module, jnp.zeros((1, 2), jnp.int32), dtype=precision.param_dtype)


def _cond(cross_dim: int, pooled: int, n_ids: int, tokens: int = _TOKENS) -> dict:
    return {"encoder_hidden_states": _sds((1, tokens, cross_dim)), "text_embeds": _sds((1, pooled)),
            "time_ids": _sds((1, n_ids))}


def _pooled(unet_cfg: dict, n_ids: int) -> int:
    return unet_cfg["projection_class_embeddings_input_dim"] - n_ids * unet_cfg["addition_time_embed_dim"]


def latent_factor(arch: Callable[[str], dict]) -> int:
    """How much the SDXL VAE of ``arch`` downsamples (8 for the official one)."""
    return 2 ** (len(arch("sdxl-base/vae").get("block_out_channels", (0,) * 4)) - 1)


def _pipeline(unet, scheduler_config, name):
    from sculptjax.models.pipeline import Pipeline

    return Pipeline(unet, None, None, None, None, None, None, dict(scheduler_config), {}, Path(name))


def plan_enhance_programs(arch: Callable[[str], dict], precision: Precision, cfg: EnhanceConfig, size: int,
                          grid: int = 1, devices=None, tokens: int = _TOKENS,
                          refiner_tokens: int = _TOKENS) -> List[StagePlan]:
    """The base program (inversion and PnP sampling with the depth ControlNet, K = ``grid`` knob
    settings) and, when ``cfg`` runs the refiner, the refiner's own program, as ``run_enhance_fn``
    runs them; ``tokens`` / ``refiner_tokens``: the prompts' sequence lengths. Returns [base plan,
    refiner plan]."""
    from sculptjax.models.pipeline import Component

    ucfg, rcfg = arch("sdxl-base/unet"), arch("sdxl-refiner/unet")
    unet = Component(*abstract_unet(ucfg, precision))
    control = Component(*abstract_controlnet(arch("controlnet-depth"), precision)) if cfg.use_depth_control else None
    refiner = None
    if cfg.use_refiner:
        refiner = _pipeline(Component(*abstract_unet(rcfg, precision)), arch("sdxl-refiner/scheduler"), "refiner")
    fn = make_enhance_fn(_pipeline(unet, arch("sdxl-base/scheduler"), "base"), cfg, controlnet=control,
                         refiner=refiner, devices=devices)
    h = size // latent_factor(arch)
    base_cond = _cond(ucfg["cross_attention_dim"], _pooled(ucfg, 6), 6, tokens)
    ref_cond = None
    if refiner is not None:
        ref_cond = _cond(rcfg["cross_attention_dim"], _pooled(rcfg, 5), 5, refiner_tokens)
    conds = EnhanceConds(base_cond, base_cond, base_cond, ref_cond, ref_cond)
    lat, mask, key = _sds((h, h, 4)), _sds((size, size)), _sds((2,), jnp.uint32)
    knobs = {k: _sds((grid,)) for k in TRACED_KNOBS}
    tag = f"{size}², K={grid}, {cfg.num_inference_steps} steps"
    cp = None if control is None else control.params
    plans = [plan_program(f"enhance/base{'' if grid == 1 else f'-grid{grid}'}", fn.run,
                          (unet.params, cp, lat, lat, _sds((1, size, size, 3)), mask, conds, key, knobs),
                          params=(unet.params, cp), precision=precision.name,
                          what=f"inversion + PnP sampling, base UNet{' + depth ControlNet' if cp else ''}, {tag}")]
    if fn.refine is not None:
        zs = _sds((grid, h, h, 4))
        plans.append(plan_program(f"enhance/refiner{'' if grid == 1 else f'-grid{grid}'}", fn.refine,
                                  (refiner.unet.params, zs, lat, mask, conds, key), params=refiner.unet.params,
                                  precision=precision.name, what=f"refiner UNet (Euler after the handoff), {tag}"))
    return plans


def plan_prompts(arch: Callable[[str], dict], precision: Precision) -> StagePlan:
    """Both SDXL text encoders on one 77-token prompt (the encoders run before, and are released
    before, the sampling programs)."""
    from sculptjax.models.clip_text import clip_text_forward

    m1, p1 = abstract_text_encoder(arch("sdxl-base/text_encoder"), precision)
    m2, p2 = abstract_text_encoder(arch("sdxl-base/text_encoder_2"), precision)

    def encode(p1, p2, ids):
        a, b = clip_text_forward(m1, p1, ids), clip_text_forward(m2, p2, ids)
        return jnp.concatenate([a.hidden_states[-2], b.hidden_states[-2]], -1), b.text_embeds

    return plan_program("enhance/prompts", jax.jit(encode), (p1, p2, _sds((1, _TOKENS), jnp.int32)),
                        params=(p1, p2), precision=precision.name, what="CLIP-L + bigG text encoders, 77 tokens")


def plan_vae(arch: Callable[[str], dict], precision: Precision, size: int) -> List[StagePlan]:
    """The VAE programs of the enhancement at ``size``²: encode (coarse render, background) and decode."""
    from sculptjax.pipeline.enhance_images import vae_decode_program, vae_encode_program

    module, params = abstract_vae(arch("sdxl-base/vae"), precision)
    h = size // latent_factor(arch)
    return [plan_program("enhance/vae-encode", vae_encode_program, (module, params, _sds((size, size, 3))),
                         params=params, precision=precision.name, what=f"SDXL VAE encoder, {size}²"),
            plan_program("enhance/vae-decode", vae_decode_program, (module, params, _sds((h, h, 4))),
                         params=params, precision=precision.name, what=f"SDXL VAE decoder, {size}²")]


def plan_dreambooth(arch: Callable[[str], dict], precision: Precision, size: int, remat: bool = True) -> StagePlan:
    """One DreamBooth LoRA optimiser step on the SDXL base UNet (batch 1, ``size``², the paper's 4
    accumulated micro-batches; frozen weights in the parameter dtype, LoRA and AdamW in float32)."""
    from sculptjax.diffusion.dreambooth import DreamBoothConfig, train_dreambooth

    ucfg = arch("sdxl-base/unet")
    module, params = abstract_unet(ucfg, precision)
    dcfg = DreamBoothConfig(steps=1, remat=remat, precision=precision.name, seed=0)

    def step(params, z, cond, ac, key):
        return train_dreambooth(module, params, z, cond, ac, dcfg, key).lora.weights

    h = size // latent_factor(arch)
    cond = _cond(ucfg["cross_attention_dim"], _pooled(ucfg, 6), 6)
    return plan_program("dreambooth/step", jax.jit(step), (params, _sds((h, h, 4)), cond, _sds((1000,)),
                                                           _sds((2,), jnp.uint32)),
                        params=params, precision=precision.name,
                        what=f"LoRA step, SDXL base, {size}², batch 1 x {dcfg.grad_accumulation} micro-batches"
                        f"{', remat' if remat else ''}")
