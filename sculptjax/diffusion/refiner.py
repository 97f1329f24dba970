"""SDXL refiner handoff: the last (1 - high_noise_frac) of the schedule, t < 0.1 T by default.

Notation (SDXL, Podell et al. 2023, "ensemble of expert denoisers"; Karras et al. 2022 for Euler):

    z_t       DDIM/VP latent:   z_t = sqrt(abar_t) x_0 + sqrt(1 - abar_t) eps   (what the base hands over)
    x_sigma   Euler/VE latent:  x   = x_0 + sigma eps,   sigma_t = sqrt((1 - abar_t) / abar_t)
              so x = z_t / sqrt(abar_t) = z_t * sqrt(sigma_t^2 + 1)
    cutoff    round(T (1 - high_noise_frac)): the base runs t >= cutoff, the refiner t < cutoff

The refiner runs its own Euler schedule from the first step with t < cutoff, with classifier-free
guidance and the background blend-in in Euler space (x <- m x + (1 - m)(b + sigma n)), and no
injection. The official code hands the DDIM latent z to diffusers' Euler loop unchanged, i.e.
treats z as x (a scale error of sqrt(abar) ~ 0.95 at t = 91); ``refine`` converts it.
"""

from __future__ import annotations

from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Float

from sculptjax.diffusion.euler import EulerSchedule, euler_scale_model_input, euler_step
from sculptjax.diffusion.pnp import BlendIn
from sculptjax.diffusion.sampling import guided_eps
from sculptjax.errors import InputError

__all__ = ["handoff_cutoff", "base_steps", "refiner_start_index", "refine"]


def handoff_cutoff(num_train_timesteps: int, high_noise_frac: float) -> int:
    """The discrete timestep where the refiner takes over: round(T - high_noise_frac T) (diffusers)."""
    if not 0.0 < float(high_noise_frac) < 1.0:
        raise InputError(f"high_noise_frac must be in (0, 1), got {high_noise_frac}")
    return int(round(num_train_timesteps - high_noise_frac * num_train_timesteps))


def base_steps(timesteps, cutoff: int) -> int:
    """How many leading (descending) base timesteps have t >= cutoff (static, from concrete timesteps)."""
    return int((np.asarray(timesteps) >= cutoff).sum())


def refiner_start_index(timesteps, cutoff: int) -> int:
    """Index of the refiner's first timestep below the cutoff (diffusers' ``denoising_start``).

    ``timesteps``: the refiner schedule's concrete timesteps (numpy, e.g. ``discrete_timesteps(cfg, N,
    dtype=np.float32)``, or ``EulerSchedule.timesteps`` outside jit)."""
    ts = np.asarray(timesteps)
    below = np.nonzero(ts < cutoff)[0]
    if below.size == 0:
        raise InputError(f"the refiner schedule has no timestep below {cutoff}")
    return int(below[0])


def refine(eps_fn: Callable, schedule: EulerSchedule, z: Float[Array, "h w C"], cond: Any, uncond: Any = None, *,
           start_index: int, guidance_scale=5.0, blend: Optional[BlendIn] = None) -> Float[Array, "h w C"]:
    """Finish denoising a base latent with the refiner (Euler, CFG, blend-in); returns the clean latent.

    Args:
        eps_fn: the refiner's noise predictor eps_fn(x (B,h,w,C), t, cond) (``unet_eps_fn``).
        schedule: the refiner's Euler schedule (its own scheduler config, N steps).
        z: the base's DDIM latent (h, w, C) at the noise level of ``schedule.timesteps[start_index]``.
        cond, uncond: refiner conditioning pytrees with leading axis 1 (uncond None: no guidance).
        start_index: ``refiner_start_index(schedule, cutoff)`` (static).
        guidance_scale: CFG scale (traced).
        blend: background blend-in (mask, background latent, key), or None.
    """
    n = schedule.num_inference_steps
    if not 0 <= start_index < n:
        raise InputError(f"refine: start_index={start_index} must be in [0, {n})")
    s0 = schedule.sigmas[start_index]
    x = z.astype(jnp.float32) * jnp.sqrt(s0 ** 2 + 1.0)  # VP -> VE latent

    def body(x, i):
        t = schedule.timesteps[i]
        xin = euler_scale_model_input(schedule, i, x[None])
        eps = guided_eps(eps_fn, x[None], t, cond, uncond, guidance_scale, model_input=xin)[0]
        x = euler_step(schedule, i, x, eps.astype(x.dtype)).prev_sample
        if blend is not None:
            s = schedule.sigmas[i + 1]
            nz = jax.random.normal(jax.random.fold_in(blend.key, 10_000 + i), x.shape, jnp.float32)
            m = blend.mask[..., None]
            x = m * x + (1.0 - m) * (blend.bg_latent + s * nz)
        return x, None

    x, _ = lax.scan(body, x, jnp.arange(start_index, n, dtype=jnp.int32))
    return x  # sigmas[-1] = 0: the clean latent
