"""Score distillation sampling (SDS, Poole et al. 2022, "DreamFusion", eq. 3) as threestudio does it.

Notation: x = encode(resize(render, 256)) latents, t ~ U{t_min(step) .. t_max(step)},
eps ~ N(0, I), abar_t the cumulative product of the DDPM alphas,
    x_t  = sqrt(abar_t) x + sqrt(1 - abar_t) eps          (forward diffusion)
    g    = w(t) (eps_hat(x_t, t, y) - eps),  w(t) = 1 - abar_t
    L    = 0.5 · |x - stopgrad(x - g)|^2 / B              so that dL/dx = g / B
The timestep range [t_min, t_max] (fractions of the 1000 training steps) is annealed linearly from
``[min_start, max_start]`` to ``[min_end, max_end]`` between ``anneal_start`` and
``anneal_end`` (threestudio's ``C([start_step, start, end, end_step])``).

The guidance protocol: ``guidance(images (B, H, W, 3) in [0, 1], views, key, step) -> loss``,
where ``views`` is whatever the prior conditions on (a ``ViewBatch`` of relative angles for
Zero-1-to-3). ``make_sds_guidance`` builds one from a noise predictor ``eps_fn(x_t, t, views)``
(classifier-free guidance already applied inside it) and an encoder ``encode_fn``.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from sculptjax.errors import ConfigError

__all__ = ["SDSConfig", "ViewBatch", "timestep_range", "sample_timesteps", "sds_weight",
           "sds_loss", "resize_for_guidance", "make_sds_guidance", "ddpm_alphas_cumprod"]


@dataclasses.dataclass(frozen=True)
class SDSConfig:
    """SDS schedule (defaults: the official zero123 run)."""

    num_train_timesteps: int = 1000
    min_step_start: float = 0.4
    max_step_start: float = 0.85
    min_step_end: float = 0.2
    max_step_end: float = 0.5
    anneal_start: int = 0
    anneal_end: int = 200
    resolution: int = 256          # renders are resized to this before VAE encoding
    grad_clip: float = 0.0         # 0: no clipping of g (threestudio's grad_clip: null)

    def __post_init__(self):
        for lo, hi in ((self.min_step_start, self.max_step_start), (self.min_step_end, self.max_step_end)):
            if not (0.0 <= lo <= hi <= 1.0):
                raise ConfigError(f"sds: need 0 <= min_step <= max_step <= 1, got [{lo}, {hi}]")
        if self.anneal_end < self.anneal_start:
            raise ConfigError("sds: anneal_end must be >= anneal_start")


class ViewBatch(NamedTuple):
    """Spherical camera parameters of B random views (degrees, world units), each (B,)."""

    elevation: Float[Array, "B"]
    azimuth: Float[Array, "B"]
    distance: Float[Array, "B"]


def ddpm_alphas_cumprod(num_train_timesteps: int = 1000, beta_start: float = 0.00085,
                        beta_end: float = 0.012) -> Float[Array, "T"]:
    """abar_t of the "scaled_linear" DDPM schedule of Stable Diffusion / Zero-1-to-3."""
    betas = jnp.linspace(beta_start ** 0.5, beta_end ** 0.5, num_train_timesteps, dtype=jnp.float32) ** 2
    return jnp.cumprod(1.0 - betas)


def timestep_range(step, cfg: SDSConfig):
    """(t_min, t_max) as int32 timesteps at training ``step`` (traced)."""
    span = max(cfg.anneal_end - cfg.anneal_start, 1)
    f = jnp.clip((jnp.asarray(step, jnp.float32) - cfg.anneal_start) / span, 0.0, 1.0)
    lo = cfg.min_step_start + (cfg.min_step_end - cfg.min_step_start) * f
    hi = cfg.max_step_start + (cfg.max_step_end - cfg.max_step_start) * f
    n = jnp.float32(cfg.num_train_timesteps)
    # threestudio: int(num_train_timesteps * percent)
    return jnp.floor(n * lo + 1e-4).astype(jnp.int32), jnp.floor(n * hi + 1e-4).astype(jnp.int32)


def sample_timesteps(key, step, batch: int, cfg: SDSConfig) -> Int[Array, "B"]:
    """t ~ U{t_min .. t_max} (both ends included), one per view."""
    lo, hi = timestep_range(step, cfg)
    return jax.random.randint(key, (batch,), lo, hi + 1, dtype=jnp.int32)


def sds_weight(alphas_cumprod: Float[Array, "T"], t: Int[Array, "B"]) -> Float[Array, "B"]:
    """w(t) = 1 - abar_t."""
    return 1.0 - alphas_cumprod[t]


def sds_loss(latents: Float[Array, "B ..."], eps_hat: Float[Array, "B ..."], noise: Float[Array, "B ..."],
             weight: Float[Array, "B"], grad_clip: float = 0.0) -> Float[Array, ""]:
    """0.5 |x - sg(x - g)|^2 / B with g = w (eps_hat - eps): its gradient w.r.t. x is g / B."""
    shape = (-1,) + (1,) * (latents.ndim - 1)
    g = weight.reshape(shape) * jax.lax.stop_gradient(eps_hat - noise)
    g = jnp.nan_to_num(g)
    if grad_clip > 0:
        g = jnp.clip(g, -grad_clip, grad_clip)
    target = jax.lax.stop_gradient(latents - g)
    return 0.5 * jnp.sum((latents - target) ** 2) / latents.shape[0]


def resize_for_guidance(images: Float[Array, "B H W 3"], size: int) -> Float[Array, "B S S 3"]:
    """Bilinear resize without antialiasing (torch's interpolate(..., 'bilinear', align_corners=False))."""
    if images.shape[1] == size and images.shape[2] == size:
        return images
    return jax.image.resize(images, (images.shape[0], size, size, images.shape[3]), "bilinear",
                            antialias=False)


def make_sds_guidance(eps_fn: Callable, encode_fn: Callable, alphas_cumprod: Float[Array, "T"],
                      cfg: SDSConfig) -> Callable:
    """``guidance(images, views, key, step) -> loss`` computing SDS with ``eps_fn`` as the prior.

    eps_fn(x_t (B, h, w, c), t (B,), views) -> eps_hat (B, h, w, c), CFG included.
    encode_fn(images (B, S, S, 3) in [0, 1]) -> latents (B, h, w, c).
    """
    def guidance(images, views, key, step):
        k_t, k_n = jax.random.split(key)
        x = encode_fn(resize_for_guidance(images, cfg.resolution))
        b = x.shape[0]
        t = sample_timesteps(k_t, step, b, cfg)
        noise = jax.random.normal(k_n, x.shape, jnp.float32)
        ab = alphas_cumprod[t].reshape((-1,) + (1,) * (x.ndim - 1))
        x_t = jnp.sqrt(ab) * jax.lax.stop_gradient(x) + jnp.sqrt(1.0 - ab) * noise
        eps_hat = eps_fn(x_t, t, views)
        return sds_loss(x, eps_hat, noise, sds_weight(alphas_cumprod, t), cfg.grad_clip)

    return guidance
