"""SDXL inpainting with a 9-channel UNet, as diffusers' ``StableDiffusionXLInpaintPipeline``.

Notation (Rombach et al. 2022, sec. 4.3 "inpainting"; Podell et al. 2023 for the SDXL conditioning):

    x        (H, W, 3)  the photo in [0, 1];  m (H, W) the hole, binarised: 1 where m >= 0.5
    E, D     the VAE encoder (posterior mean, times ``scaling_factor``) and decoder
    m_lat    (h, w, 1)  m resized to the latent grid (torch ``F.interpolate(mode='nearest')``)
    c_img    (h, w, C)  E((2x - 1) · (m < 0.5)): the masked image's latent (the hole is grey)
    z_img    (h, w, C)  E(x): the latent ``strength`` < 1 starts from
    UNet input at step i: concat(scale_i(z_i), m_lat, c_img) along channels (C + 1 + C = 9)

Strength s with N steps (diffusers' ``get_timesteps``): k = min(int(N s), N) steps run, from index
N - k. With s = 1 the start latent is the noise n times ``init_noise_sigma``; otherwise it is z_img
noised to the first timestep run (DDIM: sqrt(abar) z_img + sqrt(1 - abar) n; Euler: z_img + sigma n).
Every step uses classifier-free guidance, eps = eps_u + g (eps_c - eps_u), over the batch
[uncond; cond] with SDXL's added conditioning (pooled text embeds and time ids).

The start index is traced, so every strength with the same N reuses one compilation. Two departures
from diffusers, both deliberate: the VAE latents are the posterior means (diffusers draws posterior
samples, whose spread is small next to the scheduler's noise) so that the only randomness is
the explicit noise; and ``paste_back`` optionally copies the photo's pixels outside the hole into the
decoded result (diffusers pastes only with ``padding_mask_crop``).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable, NamedTuple, Optional, Tuple, Union

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from sculptjax.diffusion.blend import resize_mask_nearest
from sculptjax.diffusion.ddim import DDIMSchedule, add_noise, ddim_schedule, ddim_step
from sculptjax.diffusion.euler import EulerSchedule, euler_add_noise, euler_scale_model_input, euler_schedule, \
    euler_step
from sculptjax.diffusion.sampling import guided_eps
from sculptjax.diffusion.schedules import ScheduleConfig
from sculptjax.errors import ConfigError, InputError, WeightsError

__all__ = ["SDXL_INPAINT_REPO", "SDXLInpaintConfig", "InpaintLatents", "InpaintResult", "inpaint_start",
           "inpaint_mask_latent", "inpaint_schedule", "inpaint_sample", "check_inpainting_pipeline", "sdxl_inpaint"]

SDXL_INPAINT_REPO = "diffusers/stable-diffusion-xl-1.0-inpainting-0.1"
"""The Hugging Face repo of the SDXL inpainting pipeline (diffusers layout, 9-channel UNet)."""

Schedule = Union[DDIMSchedule, EulerSchedule]


@dataclasses.dataclass
class SDXLInpaintConfig:
    """Knobs of the SDXL background fill. Steps, guidance and strength are the model card's of
    diffusers/stable-diffusion-xl-1.0-inpainting-0.1 (diffusers' own call default strength is 0.9999,
    which runs the same N - 1 steps for N <= 100). ``size``: the longer side the fill runs at (SDXL's
    1024); the prompts ask for background, not for a new object in the hole."""

    prompt: str = "empty background, nothing in the foreground, high quality photo, detailed"
    negative_prompt: str = "object, person, animal, text, watermark, blurry, low quality, artifacts"
    num_inference_steps: int = 20
    guidance_scale: float = 8.0
    strength: float = 0.99
    size: int = 1024


class InpaintLatents(NamedTuple):
    """What the UNet is conditioned on and starts from, each with a leading batch axis B:
    mask (B, h, w, 1) in {0, 1}; masked_image (B, h, w, C) = c_img; image (B, h, w, C) = z_img."""

    mask: jax.Array
    masked_image: jax.Array
    image: jax.Array


class InpaintResult(NamedTuple):
    """image (H, W, 3) in [0, 1]; latents (h, w, C): the final diffusion latent."""

    image: np.ndarray
    latents: np.ndarray


def inpaint_start(num_inference_steps: int, strength: float) -> Tuple[int, bool]:
    """(first step index N - min(int(N s), N), whether to start from pure noise: s == 1)."""
    s = float(strength)
    if not 0.0 < s <= 1.0:
        raise InputError(f"inpainting strength must be in (0, 1], got {strength}")
    n = int(num_inference_steps)
    k = min(int(n * s), n)
    if k < 1:
        raise InputError(f"inpainting strength {s} with {n} steps runs no step; raise the strength or the steps")
    return n - k, s == 1.0


def inpaint_mask_latent(mask: Float[Array, "H W"], latent_size: Tuple[int, int]) -> Float[Array, "h w"]:
    """The UNet's mask channel: ``mask >= 0.5`` (diffusers binarises so) resized nearest to the latents."""
    m = (jnp.asarray(mask, jnp.float32) >= 0.5).astype(jnp.float32)
    return resize_mask_nearest(m, latent_size)


def inpaint_schedule(scheduler_config: Optional[dict], num_inference_steps: int, source: str = "scheduler") -> Schedule:
    """The DDIM or Euler schedule a pipeline folder's ``scheduler_config.json`` names (``_class_name``)."""
    if not scheduler_config:
        raise ConfigError(f"{source}: the pipeline folder has no scheduler/scheduler_config.json")
    cfg = ScheduleConfig.from_dict(scheduler_config, source=source)
    name = scheduler_config.get("_class_name", "DDIMScheduler")
    if name == "DDIMScheduler":
        return ddim_schedule(cfg, num_inference_steps)
    if name == "EulerDiscreteScheduler":
        return euler_schedule(cfg, num_inference_steps)
    raise ConfigError(f"{source}: scheduler {name!r} is not supported for inpainting; sculptjax runs "
                      "'DDIMScheduler' or 'EulerDiscreteScheduler' (edit _class_name in scheduler_config.json)")


def _start_latent(schedule: Schedule, noise, image, start_index, from_noise):
    if isinstance(schedule, EulerSchedule):
        noised = euler_add_noise(schedule, start_index, image, noise)
        pure = noise * schedule.init_noise_sigma
    else:
        noised = add_noise(schedule.alphas_cumprod, image, noise, schedule.timesteps[start_index])
        pure = noise
    return jnp.where(jnp.asarray(from_noise), pure, noised)


def inpaint_sample(eps_fn: Callable, schedule: Schedule, noise: Float[Array, "B h w C"], latents: InpaintLatents,
                   cond: Any, uncond: Any = None, *, start_index=0, from_noise=True, guidance_scale=7.5,
                   guidance_rescale=0.0) -> Float[Array, "B h w C"]:
    """Inpainting sampling loop over steps start_index .. N-1; returns the final latents (B, h, w, C).

    eps_fn(x (B', h, w, 2C+1), t, cond) -> (B', h, w, C); cond / uncond as ``sdxl_conditioning``
    makes them (uncond None: no guidance). ``start_index`` and ``from_noise`` (``inpaint_start``) and
    the guidance scale may be traced. Deterministic DDIM (eta = 0) or Euler (s_churn = 0) steps.
    """
    for name, a in (("masked_image", latents.masked_image), ("image", latents.image)):
        if a.shape != noise.shape:
            raise InputError(f"inpaint_sample: {name} latents {a.shape} differ from the noise {noise.shape}")
    if latents.mask.shape != noise.shape[:-1] + (1,):
        raise InputError(f"inpaint_sample: mask {latents.mask.shape} must be {noise.shape[:-1] + (1,)}")
    euler = isinstance(schedule, EulerSchedule)
    n = schedule.num_inference_steps
    x0 = _start_latent(schedule, noise.astype(jnp.float32), latents.image.astype(jnp.float32), start_index,
                       from_noise)

    def body(i, x):
        t = schedule.timesteps[i]
        xin = euler_scale_model_input(schedule, i, x) if euler else x
        model_in = jnp.concatenate([xin, latents.mask.astype(x.dtype), latents.masked_image.astype(x.dtype)], -1)
        eps = guided_eps(eps_fn, x, t, cond, uncond, guidance_scale, guidance_rescale, model_input=model_in)
        step = euler_step if euler else ddim_step
        return step(schedule, i, x, eps.astype(x.dtype)).prev_sample

    return jax.lax.fori_loop(jnp.asarray(start_index, jnp.int32), n, body, x0)


def check_inpainting_pipeline(pipe) -> None:
    """Raise WeightsError unless ``pipe`` (``models.pipeline.Pipeline``) has a VAE and an inpainting
    UNet: in_channels = 2 · latent channels + 1 (the 4 + 1 + 4 of SDXL inpainting)."""
    if pipe.vae is None:
        raise WeightsError(f"{pipe.folder}: an inpainting pipeline needs a vae folder")
    c = pipe.vae.module.cfg.latent_channels
    got = pipe.unet.module.config.in_channels
    if got != 2 * c + 1:
        raise WeightsError(f"{pipe.folder}: the unet has {got} input channels; an inpainting UNet has {2 * c + 1} "
                           f"({c} latent + 1 mask + {c} masked-image channels). Use an inpainting pipeline such as "
                           f"{SDXL_INPAINT_REPO}, or a classical inpainting method")
    if pipe.vae.module.cfg.latents_mean is not None:
        raise ConfigError(f"{pipe.folder}: a VAE with latents_mean / latents_std is not supported for inpainting")


def _time_ids(pipe, size):
    from sculptjax.models.pipeline import sdxl_refiner_time_ids, sdxl_time_ids

    if pipe.model_index.get("requires_aesthetics_score", False):
        return sdxl_refiner_time_ids(size, (0, 0), 6.0), sdxl_refiner_time_ids(size, (0, 0), 2.5)
    return sdxl_time_ids(size), None


@functools.partial(jax.jit, static_argnums=(0, 1, 13))
def _inpaint_jit(unet_module, vae_module, unet_params, vae_params, schedule, image, mask, noise, cond, uncond,
                 start_index, from_noise, guidance_scale, guidance_rescale):
    from sculptjax.models.vae import decode_diffusion_latent, encode_diffusion_latent

    def encode(x):  # x in [-1, 1]
        return encode_diffusion_latent(vae_module, vae_params, x[None])

    keep = (mask < 0.5).astype(jnp.float32)[..., None]
    x = image * 2.0 - 1.0  # the masked image is zero (grey) in the hole, in [-1, 1] as diffusers'
    lat = InpaintLatents(inpaint_mask_latent(mask, noise.shape[:2])[None, ..., None], encode(x * keep), encode(x))

    def eps_fn(x, t, c):
        added = {"text_embeds": c["text_embeds"], "time_ids": c["time_ids"]}
        return unet_module.apply({"params": unet_params}, x, t, c["encoder_hidden_states"], added_cond=added)

    z = inpaint_sample(eps_fn, schedule, noise[None], lat, cond, uncond, start_index=start_index,
                       from_noise=from_noise, guidance_scale=guidance_scale, guidance_rescale=guidance_rescale)
    img = decode_diffusion_latent(vae_module, vae_params, z)[0]
    return jnp.clip(img / 2.0 + 0.5, 0.0, 1.0), z[0]


def sdxl_inpaint(pipe, image: Float[np.ndarray, "H W 3"], mask: Float[np.ndarray, "H W"], *, prompt: str,
                 negative_prompt: Optional[str] = None, num_inference_steps: int = 50, strength: float = 0.99,
                 guidance_scale=7.5, guidance_rescale=0.0, key: Optional[jax.Array] = None,
                 noise: Optional[Float[np.ndarray, "h w C"]] = None, paste_back: bool = False) -> InpaintResult:
    """Fill the hole ``mask >= 0.5`` of ``image`` with an SDXL inpainting pipeline; ``InpaintResult``.

    pipe: a loaded ``models.pipeline.Pipeline`` with an inpainting UNet. image (H, W, 3) in [0, 1]
    and mask (H, W) at the same size, H and W multiples of the VAE's downscale. The initial noise is
    ``noise`` (h, w, C) or drawn from ``key``. ``paste_back`` keeps the photo's pixels outside the hole.
    """
    from sculptjax.models.pipeline import encode_prompt_sdxl, sdxl_conditioning

    check_inpainting_pipeline(pipe)
    img = np.asarray(image, np.float32)
    m = np.asarray(mask, np.float32)
    if img.ndim != 3 or img.shape[-1] != 3:
        raise InputError(f"sdxl_inpaint expects an (H, W, 3) image, got shape {img.shape}")
    if m.shape != img.shape[:2]:
        raise InputError(f"sdxl_inpaint: mask shape {m.shape} does not match the image's {img.shape[:2]}; "
                         "resize the mask to the image first")
    f, c = pipe.vae.module.cfg.downscale, pipe.vae.module.cfg.latent_channels
    H, W = img.shape[:2]
    if H % f or W % f:
        raise InputError(f"sdxl_inpaint: image size {W}x{H} must be a multiple of {f} (the VAE's downscale)")
    shape = (H // f, W // f, c)
    if noise is None:
        if key is None:
            raise InputError("sdxl_inpaint: pass a PRNG `key` or the initial `noise`")
        noise = jax.random.normal(key, shape, jnp.float32)
    elif tuple(noise.shape) != shape:
        raise InputError(f"sdxl_inpaint: noise shape {tuple(noise.shape)} must be {shape}")
    start, from_noise = inpaint_start(num_inference_steps, strength)
    schedule = inpaint_schedule(pipe.scheduler_config, num_inference_steps, f"{pipe.folder}/scheduler")
    cfg_on = not (isinstance(guidance_scale, (int, float)) and guidance_scale <= 1.0)  # diffusers' rule
    emb = encode_prompt_sdxl(pipe, [prompt], None if negative_prompt is None else [negative_prompt],
                             do_classifier_free_guidance=cfg_on)
    tid, neg_tid = _time_ids(pipe, (H, W))
    cond, uncond = sdxl_conditioning(emb, tid, neg_tid)
    out, z = _inpaint_jit(pipe.unet.module, pipe.vae.module, pipe.unet.params, pipe.vae.params, schedule,
                          jnp.asarray(img), jnp.asarray(m), jnp.asarray(noise, jnp.float32), cond, uncond,
                          jnp.int32(start), jnp.bool_(from_noise), jnp.float32(guidance_scale),
                          float(guidance_rescale))
    out = np.asarray(out, np.float32)
    if paste_back:
        out = np.where((m >= 0.5)[..., None], out, img).astype(np.float32)
    return InpaintResult(out, np.asarray(z, np.float32))
