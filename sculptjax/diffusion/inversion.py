"""DDIM inversion of the coarse rendering with depth control (Image Sculpting, Algorithm 1, l. 2-4).

Notation (DDIM, Song et al. 2021, eq. 12 run backwards; diffusers' ``DDIMInverseScheduler``):

    z_0        (h, w, C)  VAE posterior mean of the coarse rendering (times the VAE scaling factor)
    t_k        ascending inversion timesteps, k = 0 .. N-1 (``DDIMInverseSchedule.timesteps``)
    eps        eps_theta(z, t_k, c) + ControlNet(depth, scale s_c): the inversion prompt
               ``a photo of <class>``, no classifier-free guidance (official: s_c = 0.5)
    z_{t_k}    = sqrt(abar_{t_k}) x0_hat + sqrt(1 - abar_{t_k}) eps,  x0_hat from the level before

``invert_latent`` returns every intermediate latent ``[z_{t_0}, ..., z_{t_{N-1}}]`` (N, h, w, C): the
PnP source stream replays them in reverse (sampling step i, at t = t_{N-1-i}, uses ``latents[N-1-i]``),
as the official ``latents_inv[-i-1]`` does. The control depth is the one rendered from the *deformed*
mesh (``RenderResult.control_depth``), never an estimated one. The step itself is the shared
``sculptjax.diffusion.sampling.ddim_invert``; this module wires in the ControlNet.
"""

from __future__ import annotations

from typing import Any, Optional

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.diffusion.ddim import DDIMInverseSchedule
from sculptjax.diffusion.pnp import ControlFn, UNetFn, controlled_eps_fn
from sculptjax.diffusion.sampling import ddim_invert
from sculptjax.errors import InputError

__all__ = ["invert_latent"]


def invert_latent(unet_fn: UNetFn, schedule: DDIMInverseSchedule, z0: Float[Array, "h w C"], cond: Any, *,
                  control_fn: Optional[ControlFn] = None, control_image: Optional[Float[Array, "1 H W 3"]] = None,
                  control_scale=0.5, num_steps: Optional[int] = None) -> Float[Array, "N h w C"]:
    """Deterministic, depth-controlled DDIM inversion of one latent; the latent after every step.

    Args:
        unet_fn, control_fn: model functions (see ``sculptjax.diffusion.pnp``); ``control_fn`` None
            inverts without control (the "no depth control" ablation).
        schedule: ascending inversion schedule (``ddim_inverse_schedule(cfg, N)``).
        z0: clean latent (h, w, C).
        cond: the inversion prompt's conditioning, leading batch axis 1.
        control_image: (1, H, W, 3) ControlNet input in [0, 1] (the normalised control depth).
        control_scale: ControlNet conditioning scale (traced).
        num_steps: stop after this many steps (static); default all N.

    Returns:
        (num_steps, h, w, C): ``out[k]`` is the latent at noise level ``schedule.timesteps[k]``.
    """
    z0 = jnp.asarray(z0)
    if z0.ndim != 3:
        raise InputError(f"invert_latent expects one (h, w, C) latent, got shape {z0.shape}")
    if control_fn is not None and control_image is None:
        raise InputError("invert_latent: control_fn given without control_image")
    eps_fn = controlled_eps_fn(unet_fn, control_fn, control_image, control_scale)
    res = ddim_invert(lambda x, t, c: eps_fn(x, t, c), schedule, z0[None], cond, num_steps=num_steps,
                      return_trajectory=True)
    return res.trajectory[:, 0]
