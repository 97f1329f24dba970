"""The coarse-to-fine generative enhancement stage (Image Sculpting, Sec. 3.3, Algorithm 1).

    coarse render ──VAE mean──▶ z_0 ──depth-ControlNet DDIM inversion (prompt "a photo of <class>")──▶ z^src_{1..N}
    z^src_N ──PnP sampling: [source, uncond, cond] per step, features while t > tau_f T, attn1 q/k while
             t > tau_A T, CFG g, blend-in with the inpainted background──▶ z_{t_cut} ──refiner (Euler)──▶ z_0'
    z_0' ──VAE decode──▶ edited photo

Every baseline / ablation of the paper's Table 1 and injection-layer figure is a switch of
:class:`EnhanceConfig` (see ``ABLATIONS``): SDEdit at t0 = 0.4 / 0.6, DreamBooth alone (sampling from
the inverted noise without injection), without feature injection, without depth control, without
blend-in, without refiner, and injection layer subsets.

Prompts (official code): target ``a photo of sks <class>`` plus ``, front view`` / ``, side view`` /
``, back view`` by the mesh azimuth (front within 45 deg of 0, back within 45 deg of 180, else side;
the back view drops the negative prompt); the source stream and the inversion use ``a photo of
<class>``; the refiner gets the target prompt without the rare token.

Model functions over loaded components (``sculptjax.models.pipeline.Component``) use the conditioning
pytree of ``sculptjax.models.pipeline.sdxl_conditioning``: {'encoder_hidden_states', 'text_embeds',
'time_ids'}, each with a leading batch axis.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple, Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from sculptjax.diffusion.blend import latent_mask
from sculptjax.diffusion.ddim import ddim_inverse_schedule, ddim_schedule
from sculptjax.diffusion.euler import euler_schedule
from sculptjax.diffusion.inversion import invert_latent
from sculptjax.diffusion.pnp import BlendIn, controlled_eps_fn, make_pnp_cond, pnp_sample
from sculptjax.diffusion.refiner import base_steps, handoff_cutoff, refine, refiner_start_index
from sculptjax.diffusion.schedules import ScheduleConfig, discrete_timesteps
from sculptjax.diffusion.sdedit import sdedit_sample
from sculptjax.errors import ConfigError, InputError
from sculptjax.models.injection import InjectionPlan
from sculptjax.precision import to_float32

__all__ = [
    "EnhanceConfig", "ABLATIONS", "ablation_config", "OFFICIAL_NEGATIVE_PROMPT", "view_of_azimuth",
    "view_prompts", "instance_prompt", "inversion_prompt", "sdxl_unet_fn", "sdxl_control_fn",
    "select_injection_plan", "EnhanceModels", "EnhanceConds", "EnhanceResult", "enhance_latents",
    "enhance_base_latents", "enhance_refine_latents", "refiner_runs",
]

OFFICIAL_NEGATIVE_PROMPT = "ugly, blurry, low res, unrealistic, worst quality, low quality, jpeg artifacts"


@dataclasses.dataclass
class EnhanceConfig:
    """Knobs of the stage; defaults are the paper's / official code's.

    mode: 'pnp' (ours), 'sdedit' (baseline), 'dreambooth' (the LoRA model from the inverted noise,
    no injection). feature_layers / attention_layers: diffusers-name prefixes selecting injection
    sites among ``UNet2DCondition.site_names()`` (official: resnets of up_blocks.0, every decoder attn1).
    """

    class_name: str = "object"
    rare_token: str = "sks"
    mode: str = "pnp"
    num_inference_steps: int = 100
    guidance_scale: float = 5.0
    controlnet_scale: float = 0.5
    tau_f: float = 0.2
    tau_A: float = 0.5
    feature_layers: Tuple[str, ...] = ("up_blocks.0.",)
    attention_layers: Tuple[str, ...] = ("up_blocks.",)
    use_feature_injection: bool = True
    use_attention_injection: bool = True
    use_depth_control: bool = True
    use_blend: bool = True
    use_refiner: bool = True
    high_noise_frac: float = 0.9
    refiner_guidance_scale: float = 5.0
    mask_dilation: int = 41
    sdedit_strength: float = 0.4
    negative_prompt: str = OFFICIAL_NEGATIVE_PROMPT
    azimuth: float = 0.0
    view_suffix: bool = True
    inpaint_method: str = "biharmonic"
    seed: int = 1

    def __post_init__(self):
        if self.mode not in ("pnp", "sdedit", "dreambooth"):
            raise ConfigError(f"enhance.mode={self.mode!r} must be 'pnp', 'sdedit' or 'dreambooth'")
        for k in ("tau_f", "tau_A"):
            if not 0.0 <= float(getattr(self, k)) <= 1.0:
                raise ConfigError(f"enhance.{k}={getattr(self, k)} must be in [0, 1]")
        if self.num_inference_steps < 1:
            raise ConfigError(f"enhance.num_inference_steps={self.num_inference_steps} must be >= 1")


ABLATIONS = {
    "ours": {},
    "sdedit_0.4": {"mode": "sdedit", "sdedit_strength": 0.4, "use_refiner": False},
    "sdedit_0.6": {"mode": "sdedit", "sdedit_strength": 0.6, "use_refiner": False},
    "dreambooth": {"mode": "dreambooth"},
    "no_feature_injection": {"use_feature_injection": False},
    "no_attention_injection": {"use_attention_injection": False},
    "no_depth_control": {"use_depth_control": False},
    "no_blend": {"use_blend": False},
    "no_refiner": {"use_refiner": False},
    "inject_up0_attention": {"attention_layers": ("up_blocks.0.",)},
    "inject_up1_attention": {"attention_layers": ("up_blocks.1.",)},
    "inject_up01_resnets": {"feature_layers": ("up_blocks.0.", "up_blocks.1.")},
}
"""The rows of the paper's Table 1 and its injection-layer study, as EnhanceConfig overrides."""


def ablation_config(name: str, base: Optional[EnhanceConfig] = None) -> EnhanceConfig:
    """``base`` (default EnhanceConfig()) with the overrides of ablation ``name``."""
    if name not in ABLATIONS:
        raise ConfigError(f"unknown ablation {name!r}; choose one of {sorted(ABLATIONS)}")
    return dataclasses.replace(base or EnhanceConfig(), **ABLATIONS[name])


def view_of_azimuth(azimuth_deg: float) -> str:
    """'front' (|a| < 45), 'back' (|a| > 135) or 'side', with a wrapped to [-180, 180) (official)."""
    a = (float(azimuth_deg) + 180.0) % 360.0 - 180.0
    if -45.0 < a < 45.0:
        return "front"
    if a > 135.0 or a < -135.0:
        return "back"
    return "side"


def view_prompts(prompt: str, negative_prompt: str, azimuth_deg: float) -> Tuple[str, str]:
    """(prompt + ', <view> view', negative prompt; empty for the back view) as the official code."""
    v = view_of_azimuth(azimuth_deg)
    return f"{prompt}, {v} view", ("" if v == "back" else negative_prompt)


def instance_prompt(class_name: str, rare_token: str = "sks") -> str:
    return f"a photo of {rare_token} {class_name}"


def inversion_prompt(class_name: str) -> str:
    return f"a photo of {class_name}"


def _added(cond):
    if "text_embeds" in cond:
        return {"text_embeds": cond["text_embeds"], "time_ids": cond["time_ids"]}
    return None


def sdxl_unet_fn(unet) -> Any:
    """unet_fn(x, t, cond, *, down_residuals, mid_residual, injection) over a UNet Component.

    The UNet runs in its module's dtype; eps comes back in float32 (the CFG combination and the
    scheduler arithmetic are float32 whatever the precision; captured features keep the UNet's dtype)."""
    module, params = unet

    def unet_fn(x, t, cond, *, down_residuals=None, mid_residual=None, injection=None):
        out = module.apply({"params": params}, x, t, cond["encoder_hidden_states"], added_cond=_added(cond),
                           down_residuals=down_residuals, mid_residual=mid_residual, injection=injection)
        return (to_float32(out[0]), out[1]) if isinstance(out, tuple) else to_float32(out)

    return unet_fn


def sdxl_control_fn(controlnet) -> Any:
    """control_fn(x, t, cond, image, scale) -> (down residuals, mid residual) over a ControlNet Component."""
    module, params = controlnet

    def control_fn(x, t, cond, image, scale):
        return module.apply({"params": params}, x, t, cond["encoder_hidden_states"], image,
                            conditioning_scale=scale, added_cond=_added(cond))

    return control_fn


def select_injection_plan(site_names: dict, cfg: EnhanceConfig) -> InjectionPlan:
    """The [source, uncond, cond] plan of the sites whose names start with the configured prefixes."""
    pick = lambda names, pre, on: tuple(n for n in names if on and n.startswith(tuple(pre)))  # noqa: E731
    inject = cfg.mode == "pnp"
    res = pick(site_names["resnets"], cfg.feature_layers, inject and cfg.use_feature_injection)
    att = pick(site_names["attentions"], cfg.attention_layers, inject and cfg.use_attention_injection)
    if inject and cfg.use_feature_injection and not res:
        raise ConfigError(f"enhance.feature_layers={cfg.feature_layers} match no resnet site; sites: "
                          f"{site_names['resnets'][:4]}...")
    if inject and cfg.use_attention_injection and not att:
        raise ConfigError(f"enhance.attention_layers={cfg.attention_layers} match no attn1 site; sites: "
                          f"{site_names['attentions'][:2]}...")
    return InjectionPlan(res, att)


class EnhanceModels(NamedTuple):
    """Model functions of the stage. ``unet_fn``/``control_fn`` as in ``pnp``; ``site_names`` the
    UNet's injection sites; ``refiner_eps_fn`` eps_fn(x, t, cond) of the refiner or None;
    ``schedule_config``/``refiner_schedule_config`` ScheduleConfigs (DDIM for the base, Euler
    for the refiner)."""

    unet_fn: Any
    control_fn: Any
    site_names: dict
    schedule_config: ScheduleConfig
    refiner_eps_fn: Any = None
    refiner_schedule_config: Optional[ScheduleConfig] = None


class EnhanceConds(NamedTuple):
    """Conditioning pytrees, leading axis 1: ``source`` (inversion prompt), ``uncond`` (negative),
    ``cond`` (target prompt); ``refiner_cond``/``refiner_uncond`` for the refiner (or None)."""

    source: Any
    uncond: Any
    cond: Any
    refiner_cond: Any = None
    refiner_uncond: Any = None


class EnhanceResult(NamedTuple):
    """``latent`` (h, w, C) the final clean latent; ``inverted`` (N, h, w, C) the inversion (None for SDEdit)."""

    latent: Float[Array, "h w C"]
    inverted: Optional[Float[Array, "N h w C"]]


def enhance_latents(models: EnhanceModels, conds: EnhanceConds, cfg: EnhanceConfig, z0: Float[Array, "h w C"],
                    control_image: Optional[Float[Array, "1 H W 3"]], mask: Optional[Float[Array, "H W"]],
                    bg_latent: Optional[Float[Array, "h w C"]], key: jax.Array, *,
                    tau_f=None, tau_A=None, guidance_scale=None, controlnet_scale=None) -> EnhanceResult:
    """Algorithm 1 on latents: inversion, PnP (or a baseline), blend-in, refiner.

    Args:
        z0: the coarse rendering's latent (h, w, C) (``to_diffusion_latent`` of the VAE mean).
        control_image: (1, H, W, 3) depth ControlNet input in [0, 1], or None (no depth control).
        mask: (H, W) object mask of the *edited* render in pixels (dilated and resized here), or None.
        bg_latent: (h, w, C) latent of the inpainted background, or None (no blend-in).
        key: PRNG key (blend-in noise, SDEdit noise).
        tau_f, tau_A, guidance_scale, controlnet_scale: traced overrides of the config's values
            (so a jitted caller sweeps them without recompiling).

    It is ``enhance_base_latents`` followed by ``enhance_refine_latents`` when the refiner runs:
    a caller may run the two as separate programs (the base networks released before the refiner).
    """
    res = enhance_base_latents(models, conds, cfg, z0, control_image, mask, bg_latent, key, tau_f=tau_f,
                               tau_A=tau_A, guidance_scale=guidance_scale, controlnet_scale=controlnet_scale)
    if not refiner_runs(cfg, models.schedule_config, models.refiner_eps_fn is not None):
        return res
    return EnhanceResult(enhance_refine_latents(models, conds, cfg, res.latent, mask, bg_latent, key), res.inverted)


def refiner_runs(cfg: EnhanceConfig, schedule_config: ScheduleConfig, have_refiner: bool) -> bool:
    """Whether the refiner finishes the schedule (static): on, given, and the handoff leaves it steps."""
    if not (cfg.use_refiner and have_refiner) or cfg.mode == "sdedit":
        return False
    cutoff = handoff_cutoff(schedule_config.num_train_timesteps, cfg.high_noise_frac)
    return base_steps(discrete_timesteps(schedule_config, cfg.num_inference_steps), cutoff) < cfg.num_inference_steps


def _blend_in(cfg: EnhanceConfig, mask, bg_latent, key, hw) -> Optional[BlendIn]:
    if cfg.use_blend and mask is not None and bg_latent is not None:
        return BlendIn(latent_mask(mask, hw, cfg.mask_dilation), bg_latent, jax.random.fold_in(key, 1))
    return None


def enhance_base_latents(models: EnhanceModels, conds: EnhanceConds, cfg: EnhanceConfig, z0: Float[Array, "h w C"],
                         control_image: Optional[Float[Array, "1 H W 3"]], mask: Optional[Float[Array, "H W"]],
                         bg_latent: Optional[Float[Array, "h w C"]], key: jax.Array, *, tau_f=None, tau_A=None,
                         guidance_scale=None, controlnet_scale=None,
                         refiner_follows: Optional[bool] = None) -> EnhanceResult:
    """The base model's part of Algorithm 1 (arguments of ``enhance_latents``): inversion and PnP
    sampling (or a baseline) with blend-in, down to the refiner's handoff when the refiner follows.

    ``refiner_follows``: whether ``enhance_refine_latents`` finishes the schedule (default: whether
    ``models`` holds a refiner); the returned latent is then the DDIM latent at the handoff.
    """
    tau_f = cfg.tau_f if tau_f is None else tau_f
    tau_A = cfg.tau_A if tau_A is None else tau_A
    g = cfg.guidance_scale if guidance_scale is None else guidance_scale
    s_c = cfg.controlnet_scale if controlnet_scale is None else controlnet_scale
    z0 = to_float32(z0)  # the inversion trajectory and the sampled latents are float32
    bg_latent = None if bg_latent is None else to_float32(bg_latent)
    h, w = z0.shape[:2]
    use_control = cfg.use_depth_control and models.control_fn is not None
    if cfg.use_depth_control and models.control_fn is not None and control_image is None:
        raise InputError("enhance: depth control is on but no control image was given")
    control_fn = models.control_fn if use_control else None
    blend = _blend_in(cfg, mask, bg_latent, key, (h, w))
    N = cfg.num_inference_steps
    sched = ddim_schedule(models.schedule_config, N)
    T = models.schedule_config.num_train_timesteps
    have_refiner = models.refiner_eps_fn is not None if refiner_follows is None else refiner_follows
    use_refiner = cfg.use_refiner and have_refiner
    if cfg.use_refiner and not have_refiner:
        raise InputError("enhance: use_refiner is on but no refiner model was given "
                         "(pass its folder, or set use_refiner=false)")
    cutoff = handoff_cutoff(T, cfg.high_noise_frac) if use_refiner else 0
    eps_fn = controlled_eps_fn(models.unet_fn, control_fn, control_image, s_c)
    if cfg.mode == "sdedit":
        if use_refiner:
            raise ConfigError("enhance: mode='sdedit' runs without the refiner (set use_refiner=false)")
        z = sdedit_sample(lambda x, t, c: eps_fn(x, t, c), sched, z0, conds.cond, conds.uncond,
                          jax.random.fold_in(key, 2), strength=cfg.sdedit_strength, guidance_scale=g)
        if blend is not None:
            z = blend.mask[..., None] * z + (1.0 - blend.mask[..., None]) * bg_latent
        return EnhanceResult(z, None)
    inverted = invert_latent(models.unet_fn, ddim_inverse_schedule(models.schedule_config, N), z0, conds.source,
                             control_fn=control_fn, control_image=control_image, control_scale=s_c)
    plan = select_injection_plan(models.site_names, cfg)
    n_base = base_steps(discrete_timesteps(models.schedule_config, N), cutoff) if use_refiner else N
    if n_base < 1:
        raise ConfigError(f"enhance: high_noise_frac={cfg.high_noise_frac} leaves no base step")
    cond3 = make_pnp_cond(conds.source, conds.uncond, conds.cond)
    res = pnp_sample(eps_fn, sched, inverted, cond3, plan=plan, tau_f=tau_f, tau_A=tau_A, guidance_scale=g,
                     blend=blend, num_steps=n_base)
    return EnhanceResult(res.latent, inverted)


def enhance_refine_latents(models: EnhanceModels, conds: EnhanceConds, cfg: EnhanceConfig, z: Float[Array, "h w C"],
                           mask: Optional[Float[Array, "H W"]], bg_latent: Optional[Float[Array, "h w C"]],
                           key: jax.Array) -> Float[Array, "h w C"]:
    """The refiner's part of Algorithm 1: Euler from the handoff latent ``z`` (what
    ``enhance_base_latents`` returned) to the clean latent, with the same blend-in; ``models``
    needs only the refiner (``refiner_eps_fn``) and the base's schedule config (the handoff)."""
    if models.refiner_eps_fn is None:
        raise InputError("enhance: the refiner part needs the refiner model (refiner_eps_fn)")
    T = models.schedule_config.num_train_timesteps
    cutoff = handoff_cutoff(T, cfg.high_noise_frac)
    rcfg = models.refiner_schedule_config or models.schedule_config
    if rcfg.use_karras_sigmas:
        raise ConfigError("enhance: a refiner scheduler with use_karras_sigmas is not supported for the "
                          "handoff (its timesteps are not the discrete grid); use the default sigmas")
    N = cfg.num_inference_steps
    rs = euler_schedule(rcfg, N)
    start = refiner_start_index(discrete_timesteps(rcfg, N, dtype=np.float32), cutoff)
    return refine(models.refiner_eps_fn, rs, z, conds.refiner_cond, conds.refiner_uncond, start_index=start,
                  guidance_scale=cfg.refiner_guidance_scale, blend=_blend_in(cfg, mask, bg_latent, key, z.shape[:2]))
