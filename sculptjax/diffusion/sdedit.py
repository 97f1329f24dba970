"""SDEdit baseline (Meng et al. 2022): noise the coarse latent to t0, then denoise with CFG DDIM.

Notation: strength s in (0, 1] (the paper's Table 1 uses t0 = 0.4 T and 0.6 T); with N DDIM steps
diffusers' img2img runs the last k = min(int(N s), N) steps, starting at step N - k, from

    z_{t_start} = sqrt(abar_{t_start}) z_0 + sqrt(1 - abar_{t_start}) n,   n ~ N(0, I)

The depth ControlNet and the blend-in are optional, as in the main sampler.
"""

from __future__ import annotations

from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.diffusion.ddim import DDIMSchedule, add_noise
from sculptjax.diffusion.sampling import ddim_sample
from sculptjax.errors import InputError

__all__ = ["sdedit_start_index", "sdedit_sample"]


def sdedit_start_index(num_inference_steps: int, strength: float) -> int:
    """First DDIM step index SDEdit runs: N - min(int(N s), N) (diffusers' ``get_timesteps``)."""
    s = float(strength)
    if not 0.0 < s <= 1.0:
        raise InputError(f"SDEdit strength must be in (0, 1], got {strength}")
    k = min(int(num_inference_steps * s), num_inference_steps)
    if k < 1:
        raise InputError(f"SDEdit strength {s} with {num_inference_steps} steps runs no step")
    return num_inference_steps - k


def sdedit_sample(eps_fn: Callable, schedule: DDIMSchedule, z0: Float[Array, "h w C"], cond: Any, uncond: Any,
                  key: jax.Array, *, strength: float = 0.4, guidance_scale=5.0) -> Float[Array, "h w C"]:
    """SDEdit of one latent: noise to timesteps[start] and CFG-DDIM denoise to the end.

    eps_fn(x (B,h,w,C), t, cond) with cond/uncond leading axis 1; ``strength`` is static (it fixes the
    number of steps); the guidance scale is traced. Returns the clean latent (h, w, C).
    """
    start = sdedit_start_index(schedule.num_inference_steps, strength)
    n = jax.random.normal(key, z0.shape, jnp.float32)
    zt = add_noise(schedule.alphas_cumprod, z0.astype(jnp.float32), n, schedule.timesteps[start])
    return ddim_sample(eps_fn, schedule, zt[None], cond, uncond, guidance_scale=guidance_scale,
                       start_index=start).sample[0]
