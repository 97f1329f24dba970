"""The enhancement stage on images: prompts, VAE, background inpainting around ``enhance_latents``.

Inputs are images of one size (H, W multiples of 8; 1024 for SDXL): the photo, the coarse render
of the edited mesh, its control depth (the ControlNet input, (H, W) or (H, W, 3) in [0, 1]), the
edited object's mask and, optionally, the original object's mask in the photo (the area the
background inpainting fills; default the edited mask) or a ready background.

A device holds only the networks of the step that runs (``docs/precision.md``, "Memory plan"):
the prompts are encoded once, with the text encoders placed on the device for that call only;
the VAE, the base program (UNet and ControlNet) and the refiner's program each receive their
parameters as arguments. With weights kept in host memory (``load_enhance_weights`` does so),
each network is on the device only while its step runs; ``on_program(name)`` is called as each
step starts ('prompts', 'encode', 'base', 'refiner', 'decode').
"""

from __future__ import annotations

from functools import partial
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from sculptjax.diffusion.enhance import EnhanceConds, EnhanceConfig, instance_prompt, inversion_prompt, view_prompts
from sculptjax.diffusion.inpaint import inpaint_background
from sculptjax.errors import InputError
from sculptjax.pipeline.enhance_fn import TRACED_KNOBS, EnhanceFn, make_enhance_fn, run_enhance_fn
from sculptjax.sharding import DeviceSpec

__all__ = ["EnhancedImage", "enhance_photo", "enhance_photo_grid", "image_latent", "prompt_conds", "vae_encode_program",
           "vae_decode_program"]


class EnhancedImage(NamedTuple):
    """``image`` (H, W, 3) float32 in [0, 1]; ``background`` (H, W, 3) the inpainted background;
    ``prompt`` / ``negative_prompt`` the target prompts used."""

    image: np.ndarray
    background: np.ndarray
    prompt: str
    negative_prompt: str


def image_latent(vae, x):
    """The diffusion latent (h, w, C) of an image (H, W, 3) in [0, 1]: the scaled VAE posterior mean."""
    return vae_encode_program(vae.module, vae.params, jnp.asarray(x, jnp.float32))


# one compiled program per VAE and image size (the module is static): run op by op, the VAE at
# 1024² would be hundreds of small programs without fusion
@partial(jax.jit, static_argnums=0)
def vae_encode_program(module, params, x: Float[Array, "H W 3"]) -> Float[Array, "h w C"]:
    """The jitted VAE encode of the enhancement: image (H, W, 3) in [0, 1] -> scaled latent mean."""
    from sculptjax.models.vae import encode_diffusion_latent

    return encode_diffusion_latent(module, params, x[None] * 2.0 - 1.0)[0]


@partial(jax.jit, static_argnums=0)
def vae_decode_program(module, params, z: Float[Array, "h w C"]) -> Float[Array, "H W 3"]:
    """The jitted VAE decode of the enhancement: scaled latent (h, w, C) -> image in [-1, 1]."""
    from sculptjax.models.vae import decode_diffusion_latent

    return decode_diffusion_latent(module, params, z[None])[0]


def prompt_conds(encode, refiner_encode, cfg: EnhanceConfig, size):
    """(EnhanceConds, target prompt, negative prompt) of ``cfg`` at image size (H, W); the refiner's
    conditioning only when ``refiner_encode`` is given. ``encode(prompt, negative, cfg_on)``."""
    from sculptjax.models.pipeline import sdxl_conditioning, sdxl_refiner_time_ids, sdxl_time_ids

    prompt, negative = instance_prompt(cfg.class_name, cfg.rare_token), cfg.negative_prompt
    if cfg.view_suffix:
        prompt, negative = view_prompts(prompt, negative, cfg.azimuth)
    tid = sdxl_time_ids(size)
    cond, uncond = sdxl_conditioning(encode(prompt, negative, True), tid)
    source, _ = sdxl_conditioning(encode(inversion_prompt(cfg.class_name), None, False), tid)
    rc = ru = None
    if refiner_encode is not None:
        rprompt = prompt.replace(f"{cfg.rare_token} ", "")
        rc, ru = sdxl_conditioning(refiner_encode(rprompt, negative, True), sdxl_refiner_time_ids(size, (0, 0), 6.0),
                                   sdxl_refiner_time_ids(size, (0, 0), 2.5))
    return EnhanceConds(source, uncond, cond, rc, ru), prompt, negative


def enhance_photo_grid(base, *, knobs, **kwargs):
    """``enhance_photo`` for K settings of the traced knobs at once: one compiled, vmapped call whose
    knob axis is split across the devices of ``enhance_fn`` (or of ``devices``).

    knobs: {name: K values} for names in ``TRACED_KNOBS`` (missing names take ``cfg``'s value).
    Returns a list of K EnhancedImage, in the order of the values.
    """
    unknown = set(knobs) - set(TRACED_KNOBS)
    if unknown:
        raise InputError(f"enhance_photo_grid: {sorted(unknown)} are not traced knobs; traced: {TRACED_KNOBS}")
    lengths = {len(v) for v in knobs.values()}
    if len(lengths) != 1 or 0 in lengths:
        raise InputError(f"enhance_photo_grid: every knob needs the same non-zero number of values, got "
                         f"{ {k: len(v) for k, v in knobs.items()} }")
    return _enhance(base, knob_grid={k: [float(x) for x in v] for k, v in knobs.items()}, **kwargs)


def enhance_photo(base, *, photo, coarse, control_depth, mask, cfg: EnhanceConfig, controlnet=None, refiner=None,
                  lora=None, photo_mask=None, background=None, encode: Optional[Callable] = None,
                  refiner_encode: Optional[Callable] = None, enhance_fn: Optional[EnhanceFn] = None,
                  devices: DeviceSpec = None, on_program: Optional[Callable[[str], None]] = None) -> EnhancedImage:
    """Run Algorithm 1 on images with loaded models (see ``_enhance`` for the arguments)."""
    return _enhance(base, photo=photo, coarse=coarse, control_depth=control_depth, mask=mask, cfg=cfg,
                    controlnet=controlnet, refiner=refiner, lora=lora, photo_mask=photo_mask, background=background,
                    encode=encode, refiner_encode=refiner_encode, enhance_fn=enhance_fn, devices=devices,
                    on_program=on_program)[0]


def _enhance(base, *, photo, coarse, control_depth, mask, cfg: EnhanceConfig, controlnet=None, refiner=None,
             lora=None, photo_mask=None, background=None, encode: Optional[Callable] = None,
             refiner_encode: Optional[Callable] = None, enhance_fn: Optional[EnhanceFn] = None,
             devices: DeviceSpec = None, knob_grid=None, on_program: Optional[Callable[[str], None]] = None):
    """Run Algorithm 1 on images with loaded models; a list of EnhancedImage (one per knob setting).

    Args:
        base: the SDXL ``Pipeline`` (unet, vae, text encoders); ``controlnet`` / ``refiner``:
            a ControlNet ``Component`` and the refiner ``Pipeline``, or None. Their parameters
            may be host (numpy) trees: each is placed on the device only for its step.
        lora: DreamBooth adapters (``sculptjax.models.lora.LoRA``) merged into the base UNet, or None.
        encode(prompt, negative, cfg_on) -> SDXLPromptEmbeds; default ``encode_prompt_sdxl(base, ...)``
            (``refiner_encode`` likewise for the refiner).
        enhance_fn: the programs of ``make_enhance_fn`` for these models and ``cfg``'s settings; keep
            it to reuse its compilation across calls. Default: built here on ``devices``.
        on_program: called with each step's name as it starts (see the module docstring).
    """
    from sculptjax.models.lora import merge_lora

    step = on_program or (lambda name: None)
    photo, coarse, mask, depth = _checked_images(base, photo, coarse, mask, control_depth)
    H, W = coarse.shape[:2]
    if background is None:
        background = inpaint_background(photo, mask if photo_mask is None else photo_mask,
                                        method=cfg.inpaint_method, dilation=cfg.mask_dilation)
    background = np.asarray(background, np.float32)
    step("prompts")
    conds, prompt, negative = _encoded_prompts(base, refiner, cfg, (H, W), encode, refiner_encode)
    step("encode")
    z0, bg = image_latent(base.vae, coarse), image_latent(base.vae, background)
    grid = knob_grid or {k: [float(getattr(cfg, k))] for k in TRACED_KNOBS}
    k = len(next(iter(grid.values())))
    grid = {name: jnp.asarray(grid.get(name, [float(getattr(cfg, name))] * k), jnp.float32) for name in TRACED_KNOBS}
    if enhance_fn is None:
        enhance_fn = make_enhance_fn(base, cfg, controlnet=controlnet, refiner=refiner, devices=devices)
    # each tree is made when its program starts, so the LoRA-merged UNet lives only while it runs
    params = (lambda: base.unet.params if lora is None else merge_lora(base.unet.params, lora),
              None if controlnet is None else (lambda: controlnet.params),
              None if refiner is None else (lambda: refiner.unet.params))
    inputs = (z0, bg, jnp.asarray(depth)[None], jnp.asarray(mask), conds, jax.random.PRNGKey(cfg.seed))
    zs = run_enhance_fn(enhance_fn, cfg, params, inputs, grid, on_program=step)
    step("decode")
    out = []
    for z in zs:
        img = vae_decode_program(base.vae.module, base.vae.params, z)
        image = np.clip((np.asarray(img, np.float32) + 1.0) / 2.0, 0.0, 1.0)
        out.append(EnhancedImage(image, background, prompt, negative))
    return out


def _checked_images(base, photo, coarse, mask, control_depth):
    """(photo, coarse, mask, depth (H, W, 3)) as float32 arrays, or InputError naming the mismatch."""
    photo, coarse = np.asarray(photo, np.float32), np.asarray(coarse, np.float32)
    H, W = coarse.shape[:2]
    if photo.shape != coarse.shape or photo.ndim != 3 or H % 8 or W % 8:
        raise InputError(f"enhance: photo {photo.shape} and coarse render {coarse.shape} must be equal (H, W, 3) "
                         "with H, W multiples of 8")
    mask = np.asarray(mask, np.float32)
    if mask.shape != (H, W):
        raise InputError(f"enhance: mask shape {mask.shape} does not match the images' {(H, W)}")
    depth = np.asarray(control_depth, np.float32)
    depth = np.repeat(depth[..., None], 3, -1) if depth.ndim == 2 else depth
    if depth.shape != (H, W, 3):
        raise InputError(f"enhance: control depth shape {depth.shape} does not match the images' {(H, W)}")
    if base.vae is None:
        raise InputError(f"enhance: the base pipeline at {base.folder} has no vae")
    return photo, coarse, mask, depth


def _encoded_prompts(base, refiner, cfg: EnhanceConfig, size, encode, refiner_encode):
    """``prompt_conds`` once, the default encoders on the device for this call only (their device
    copies of host-resident weights are released when it returns)."""
    from sculptjax.models.pipeline import encode_prompt_sdxl
    from sculptjax.pipeline.enhance_models import encoders_on_device

    if encode is None:
        placed = encoders_on_device(base)
        encode = lambda p, n, g: encode_prompt_sdxl(placed, [p], None if n is None else [n],  # noqa: E731
                                                    do_classifier_free_guidance=g)
    if refiner is not None and cfg.use_refiner and refiner_encode is None:
        placed_r = encoders_on_device(refiner)
        refiner_encode = lambda p, n, g: encode_prompt_sdxl(placed_r, [p], [n],  # noqa: E731
                                                            do_classifier_free_guidance=g)
    return prompt_conds(encode, refiner_encode if cfg.use_refiner else None, cfg, size)
