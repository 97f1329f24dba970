"""Zero-1-to-3 guidance (Liu et al. 2023) for SDS, as threestudio's ``zero123-guidance``.

Conditioning on the input view I (RGB composited on white, 256^2):
    e     = CLIP_image(I)                     (1, 1, D) projected image embedding
    c_cat = VAE.encode(2I - 1).mode()         (1, h, w, 4) *unscaled* latent of the input
    T     = (radians(Δpolar), sin Δazi, cos Δazi, Δdistance),  Δpolar = -(elev - elev_cond),
            Δazi = radians(azi - azi_cond), Δdistance = dist - dist_cond
    c     = cc_projection([e, T])              772 -> 768 linear (D + 4 -> D)
The UNet (8 input channels) sees [x_t, c_cat] and cross-attends to c; the unconditional branch
uses zeros for both c and c_cat. Classifier-free guidance with scale s:
    eps_hat = eps(x_t; 0, 0) + s · (eps(x_t; c, c_cat) - eps(x_t; 0, 0))
Noisy latents come from renders resized to 256 and encoded with the VAE (sampled, times the
scaling factor); SDS with w(t) = 1 - abar_t (see ``sculptjax.nerf.sds``).

Weights: a diffusers-format Zero-1-to-3 folder with ``unet/``, ``vae/``, ``image_encoder/`` and
``cc_projection/`` (e.g. bennyguo/zero123-xl-diffusers); anything else is refused before training.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Float, Int

from sculptjax.errors import WeightsError
from sculptjax.io.config_json import read_config_json
from sculptjax.nerf.sds import (SDSConfig, ViewBatch, ddpm_alphas_cumprod, resize_for_guidance,
                                sample_timesteps, sds_loss, sds_weight)
from sculptjax.precision import resolve_precision, to_float32, vae_precision

__all__ = ["Zero123Guidance", "relative_pose", "check_zero123_folder", "load_zero123_guidance",
           "clip_preprocess", "load_cc_projection"]

_CLIP_MEAN = np.array([0.48145466, 0.4578275, 0.40821073], np.float32)
_CLIP_STD = np.array([0.26862954, 0.26130258, 0.27577711], np.float32)
_PARTS = ("unet", "vae", "image_encoder", "cc_projection")


def relative_pose(views: ViewBatch, cond_elevation, cond_azimuth, cond_distance) -> Float[Array, "B 4"]:
    """Zero-1-to-3's camera embedding T = (Δpolar rad, sin Δazi, cos Δazi, Δdistance)."""
    d_polar = jnp.deg2rad((90.0 - views.elevation) - (90.0 - cond_elevation))
    d_azi = jnp.deg2rad(views.azimuth - cond_azimuth)
    return jnp.stack([d_polar, jnp.sin(d_azi), jnp.cos(d_azi), views.distance - cond_distance], -1)


def clip_preprocess(image: Float[Array, "B H W 3"], size: int = 224) -> Float[Array, "B S S 3"]:
    """[0, 1] RGB -> CLIP input: bicubic (antialiased) resize and CLIP mean/std normalisation."""
    x = jax.image.resize(image, (image.shape[0], size, size, 3), "bicubic", antialias=True)
    return (x - jnp.asarray(_CLIP_MEAN)) / jnp.asarray(_CLIP_STD)


@struct.dataclass
class Zero123Guidance:
    """A pytree callable ``guidance(images, views, key, step) -> SDS loss`` (see module docstring).

    Traced fields: UNet/VAE params, the projection, the input's CLIP embedding and latent, the
    reference pose, the guidance scale and abar_t. Static: the modules and the SDS schedule.
    """

    unet_params: Any
    vae_params: Any
    cc_kernel: Float[Array, "K D"]
    cc_bias: Float[Array, "D"]
    clip_embed: Float[Array, "1 1 E"]
    cond_latent: Float[Array, "1 h w 4"]
    cond_elevation: Float[Array, ""]
    cond_azimuth: Float[Array, ""]
    cond_distance: Float[Array, ""]
    guidance_scale: Float[Array, ""]
    alphas_cumprod: Float[Array, "T"]
    unet: Any = struct.field(pytree_node=False)
    vae: Any = struct.field(pytree_node=False)
    sds: SDSConfig = struct.field(pytree_node=False, default=SDSConfig())

    def conditioning(self, views: ViewBatch) -> Float[Array, "B 1 D"]:
        """c = cc_projection([CLIP embedding, T]) for each view."""
        t = relative_pose(views, self.cond_elevation, self.cond_azimuth, self.cond_distance)
        b = t.shape[0]
        e = jnp.broadcast_to(self.clip_embed, (b,) + self.clip_embed.shape[1:])
        return jnp.concatenate([e, t[:, None, :]], -1) @ self.cc_kernel + self.cc_bias

    def eps(self, x_t: Float[Array, "B h w 4"], t: Int[Array, "B"], views: ViewBatch) -> Float[Array, "B h w 4"]:
        """CFG noise prediction for noisy latents x_t at timesteps t."""
        b = x_t.shape[0]
        c = self.conditioning(views)
        cat = jnp.broadcast_to(self.cond_latent, (b,) + self.cond_latent.shape[1:])
        x_in = jnp.concatenate([jnp.concatenate([x_t, jnp.zeros_like(cat)], -1),
                                jnp.concatenate([x_t, cat], -1)], 0)
        ctx = jnp.concatenate([jnp.zeros_like(c), c], 0)
        out = self.unet.apply({"params": self.unet_params}, x_in, jnp.concatenate([t, t]), ctx)
        out = to_float32(getattr(out, "sample", out))  # the CFG combination and SDS in float32
        uncond, cond = out[:b], out[b:]
        return uncond + self.guidance_scale * (cond - uncond)

    def encode(self, images: Float[Array, "B S S 3"], key) -> Float[Array, "B h w 4"]:
        """Latents of renders in [0, 1]: VAE posterior sample times the scaling factor."""
        from sculptjax.models import to_diffusion_latent, vae_encode

        post = vae_encode(self.vae, self.vae_params, images * 2.0 - 1.0)
        return to_diffusion_latent(self.vae.cfg, post.sample(key))

    def __call__(self, images: Float[Array, "B H W 3"], views: ViewBatch, key, step) -> Float[Array, ""]:
        k_enc, k_t, k_n = jax.random.split(key, 3)
        x = self.encode(resize_for_guidance(images, self.sds.resolution), k_enc)
        b = x.shape[0]
        t = sample_timesteps(k_t, step, b, self.sds)
        noise = jax.random.normal(k_n, x.shape, jnp.float32)
        ab = self.alphas_cumprod[t][:, None, None, None]
        x_t = jnp.sqrt(ab) * jax.lax.stop_gradient(x) + jnp.sqrt(1.0 - ab) * noise
        eps_hat = jax.lax.stop_gradient(self.eps(x_t, t, views))
        return sds_loss(x, eps_hat, noise, sds_weight(self.alphas_cumprod, t), self.sds.grad_clip)


def check_zero123_folder(path) -> Path:
    """The folder of a diffusers-format Zero-1-to-3 model, or WeightsError saying what is wrong."""
    from sculptjax.io.weights import resolve_model_dir

    root = resolve_model_dir(str(path))
    missing = [p for p in _PARTS if not (root / p).is_dir()]
    if missing:
        raise WeightsError(f"{root} is not a diffusers-format Zero-1-to-3 folder: missing "
                           f"{', '.join(p + '/' for p in missing)} (expected unet/, vae/, image_encoder/, "
                           "cc_projection/, e.g. bennyguo/zero123-xl-diffusers)")
    ucfg = root / "unet" / "config.json"
    if not ucfg.is_file():
        raise WeightsError(f"{root}/unet has no config.json")
    cin = read_config_json(ucfg, "Zero-1-to-3 UNet config").get("in_channels")
    if cin != 8:
        raise WeightsError(f"{root}/unet has in_channels={cin}; a Zero-1-to-3 UNet takes 8 (noisy latent + "
                           "input-view latent). This looks like a text-to-image model, not Zero-1-to-3")
    return root


def load_cc_projection(folder) -> tuple:
    """(kernel (in, out), bias (out,)) of the 772 -> 768 camera projection (torch Linear layout)."""
    from sculptjax.models.load_unet import read_diffusers_weights

    sd, file = read_diffusers_weights(Path(folder))
    want = {"projection.weight", "projection.bias"}
    if set(sd) != want:
        raise WeightsError(f"{file}: expected keys {sorted(want)}, got missing {sorted(want - set(sd))}, "
                           f"unexpected {sorted(set(sd) - want)}")
    w = np.asarray(sd["projection.weight"], np.float32)
    b = np.asarray(sd["projection.bias"], np.float32)
    if w.ndim != 2 or b.shape != (w.shape[0],) or w.shape[1] != w.shape[0] + 4:
        raise WeightsError(f"{file}: projection.weight {w.shape} / bias {b.shape} is not a (D, D + 4) linear")
    return jnp.asarray(w.T), jnp.asarray(b)


def load_zero123_guidance(path, image: Float[Array, "H W 3"], mask: Float[Array, "H W"], *,
                          elevation: float = 0.0, azimuth: float = 0.0, distance: float = 3.8,
                          guidance_scale: float = 3.0, sds: SDSConfig = SDSConfig(),
                          precision="fp32") -> Zero123Guidance:
    """Load the guidance from a Zero-1-to-3 folder and precompute the input view's conditioning.

    image (H, W, 3) in [0, 1] and mask (H, W) of the object; the input is composited on white.
    precision (``sculptjax.precision``): the UNet's and the CLIP image encoder's, the VAE's by
    ``vae_precision`` (float32 under fp16). Latents, the CFG combination, the SDS loss and so the
    gradients reaching the field stay float32.
    """
    from sculptjax.models import load_clip_vision, load_unet, load_vae

    p = resolve_precision(precision)
    root = check_zero123_folder(path)
    unet, unet_params = load_unet(root / "unet", p)
    vae, vae_params = load_vae(root / "vae", vae_precision(p))
    clip, clip_params = load_clip_vision(str(root / "image_encoder"), dtype=p)
    cc_k, cc_b = load_cc_projection(root / "cc_projection")
    emb, lat = _input_view(clip, clip_params, vae, vae_params, jnp.asarray(image, jnp.float32),
                           jnp.asarray(mask, jnp.float32), sds.resolution, p.compute_dtype)
    if emb.shape[-1] + 4 != cc_k.shape[0]:
        raise WeightsError(f"{root}: image_encoder gives {emb.shape[-1]}-d embeddings but cc_projection takes "
                           f"{cc_k.shape[0]} = D + 4 inputs")
    f32 = lambda v: jnp.asarray(v, jnp.float32)
    return Zero123Guidance(unet_params, vae_params, cc_k, cc_b, emb, lat, f32(elevation), f32(azimuth),
                           f32(distance), f32(guidance_scale), _alphas(root), unet, vae, sds)


@functools.partial(jax.jit, static_argnums=(0, 2, 6, 7))
def _input_view(clip, clip_params, vae, vae_params, image, mask, resolution: int, compute_dtype):
    """The input view composited on white and resized to ``resolution``: its CLIP embedding
    (1, 1, D) and its VAE latent (the posterior's mode), float32, in one program."""
    from sculptjax.models import vae_encode

    m = mask[..., None]
    rgb = (image * m + (1.0 - m))[None]
    rgb = jnp.clip(jax.image.resize(rgb, (1, resolution, resolution, 3), "linear", antialias=True), 0, 1)
    emb = clip.embed(clip_params, clip_preprocess(rgb, clip.cfg.image_size).astype(compute_dtype))
    return to_float32(emb)[:, None, :], vae_encode(vae, vae_params, rgb * 2.0 - 1.0).mode()


def _alphas(root: Path) -> Float[Array, "T"]:
    """abar_t from the folder's scheduler config (scaled_linear 0.00085..0.012 when absent)."""
    cfg_path = root / "scheduler" / "scheduler_config.json"
    if cfg_path.is_file():
        c = read_config_json(cfg_path, "scheduler config")
        if c.get("beta_schedule", "scaled_linear") == "scaled_linear":
            return ddpm_alphas_cumprod(c.get("num_train_timesteps", 1000), c.get("beta_start", 0.00085),
                                       c.get("beta_end", 0.012))
    return ddpm_alphas_cumprod()
