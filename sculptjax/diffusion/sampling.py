"""Sampling loops over a noise-prediction *function*, in ``lax.scan`` (one compilation per shape).

    eps_fn(x, t, cond) -> model output       x: (B, H, W, C) latents; t: () int32/float32 timestep;
                                             cond: any pytree with leading batch axis B

Classifier-free guidance (Ho & Salimans 2022, eq. 6), as diffusers' pipelines compute it:
the model runs once on the batch [uncond; cond] (2B), and

    eps = eps_u + g (eps_c - eps_u)

optionally followed by guidance rescale (Lin et al. 2024, eq. 15-16; ``rescale_noise_cfg``):
eps <- phi · eps·(std(eps_c)/std(eps)) + (1 - phi) · eps, std over all but the batch axis, unbiased.
The guidance scale ``g`` and ``phi`` are traced, so a sweep over them reuses one compilation.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.diffusion.ddim import DDIMInverseSchedule, DDIMSchedule, ddim_inverse_step, ddim_step
from sculptjax.diffusion.euler import EulerSchedule, euler_scale_model_input, euler_step
from sculptjax.errors import InputError

__all__ = ["guided_eps", "rescale_noise_cfg", "ddim_sample", "ddim_invert", "euler_sample", "SampleResult"]

EpsFn = Callable[[jax.Array, jax.Array, Any], jax.Array]


class SampleResult(NamedTuple):
    """``sample``: final latents (B H W C); ``trajectory``: (n_steps, B, H, W, C) latents after each
    step, or None when not requested."""

    sample: jax.Array
    trajectory: Optional[jax.Array]


def rescale_noise_cfg(noise_cfg: jax.Array, noise_pred_text: jax.Array, guidance_rescale) -> jax.Array:
    """Guidance rescale (Lin et al. 2024, eq. 15-16), diffusers' ``rescale_noise_cfg``; shapes (B, ...)."""
    axes = tuple(range(1, noise_cfg.ndim))
    std_text = jnp.std(noise_pred_text, axis=axes, keepdims=True, ddof=1)
    std_cfg = jnp.std(noise_cfg, axis=axes, keepdims=True, ddof=1)
    rescaled = noise_cfg * (std_text / std_cfg)
    phi = jnp.asarray(guidance_rescale, noise_cfg.dtype)
    return phi * rescaled + (1 - phi) * noise_cfg


def guided_eps(eps_fn: EpsFn, x: Float[Array, "B H W C"], t, cond, uncond, guidance_scale,
               guidance_rescale=0.0, model_input: Optional[jax.Array] = None) -> jax.Array:
    """Classifier-free-guided model output at (x, t): one eps_fn call on the batch [uncond; cond].

    ``uncond`` None means no guidance (eps_fn(x, t, cond)). ``model_input`` (default x) is what the
    network sees (Euler scales it). Returns (B, H, W, C).
    """
    xin = x if model_input is None else model_input
    if uncond is None:
        return eps_fn(xin, t, cond)
    both = jax.tree_util.tree_map(lambda u, c: jnp.concatenate([u, c], axis=0), uncond, cond)
    out = eps_fn(jnp.concatenate([xin, xin], axis=0), t, both)
    b = x.shape[0]
    out = out.astype(jnp.promote_types(out.dtype, jnp.float32))  # the CFG combination in float32 at least
    eps_u, eps_c = out[:b], out[b:]
    g = jnp.asarray(guidance_scale, out.dtype)
    eps = eps_u + g * (eps_c - eps_u)
    if not (isinstance(guidance_rescale, (int, float)) and guidance_rescale == 0):
        eps = rescale_noise_cfg(eps, eps_c, guidance_rescale)
    return eps


def _check_tree_batch(name, tree, b):
    for leaf in jax.tree_util.tree_leaves(tree):
        if leaf.shape[:1] != (b,):
            raise InputError(f"{name}: every leaf needs leading batch axis {b}, got shape {leaf.shape}")


def ddim_sample(eps_fn: EpsFn, schedule: DDIMSchedule, x_T: Float[Array, "B H W C"], cond, uncond=None, *,
                guidance_scale=7.5, guidance_rescale=0.0, eta=0.0, key: Optional[jax.Array] = None,
                start_index: int = 0, return_trajectory: bool = False) -> SampleResult:
    """DDIM sampling with classifier-free guidance over steps start_index .. N-1 (DDIM eq. 12).

    Equals diffusers' SD/SDXL pipeline loop with a DDIMScheduler (``init_noise_sigma`` is 1). With
    eta != 0 a ``key`` is required (one normal draw per step, split from it). Returns SampleResult.
    """
    b = x_T.shape[0]
    _check_tree_batch("cond", cond, b)
    if uncond is not None:
        _check_tree_batch("uncond", uncond, b)
    stochastic = not (isinstance(eta, (int, float)) and eta == 0)
    if stochastic and key is None:
        raise InputError("ddim_sample: eta may be non-zero, so pass an explicit PRNG `key`")
    n = schedule.num_inference_steps
    if not 0 <= start_index < n:
        raise InputError(f"ddim_sample: start_index={start_index} must be in [0, {n})")
    idx = jnp.arange(start_index, n, dtype=jnp.int32)
    keys = jax.random.split(key, n - start_index) if stochastic else jnp.zeros((n - start_index,), jnp.uint32)

    def body(x, inp):
        i, k = inp
        t = schedule.timesteps[i]
        eps = guided_eps(eps_fn, x, t, cond, uncond, guidance_scale, guidance_rescale)
        noise = jax.random.normal(k, x.shape, x.dtype) if stochastic else None
        out = ddim_step(schedule, i, x, eps.astype(x.dtype), eta=eta, noise=noise)
        return out.prev_sample, (out.prev_sample if return_trajectory else None)

    x, traj = jax.lax.scan(body, x_T, (idx, keys))
    return SampleResult(x, traj)


def ddim_invert(eps_fn: EpsFn, schedule: DDIMInverseSchedule, x_0: Float[Array, "B H W C"], cond, uncond=None,
                *, guidance_scale=1.0, num_steps: Optional[int] = None,
                return_trajectory: bool = True) -> SampleResult:
    """DDIM inversion x_0 -> x_T (diffusers' DDIMInverseScheduler loop): at step i the model is
    evaluated at t = timesteps[i] and the inverse step lands on t. ``num_steps`` stops early (the
    latent then sits at timesteps[num_steps-1]). The trajectory (n, B, H, W, C) holds the latent at
    each timesteps[i] — the source stream a Plug-and-Play sampler replays."""
    b = x_0.shape[0]
    _check_tree_batch("cond", cond, b)
    n = schedule.num_inference_steps if num_steps is None else int(num_steps)
    if not 1 <= n <= schedule.num_inference_steps:
        raise InputError(f"ddim_invert: num_steps={n} must be in [1, {schedule.num_inference_steps}]")

    def body(x, i):
        t = schedule.timesteps[i]
        eps = guided_eps(eps_fn, x, t, cond, uncond, guidance_scale)
        out = ddim_inverse_step(schedule, i, x, eps.astype(x.dtype))
        return out.prev_sample, (out.prev_sample if return_trajectory else None)

    x, traj = jax.lax.scan(body, x_0, jnp.arange(n, dtype=jnp.int32))
    return SampleResult(x, traj)


def euler_sample(eps_fn: EpsFn, schedule: EulerSchedule, x: Float[Array, "B H W C"], cond, uncond=None, *,
                 guidance_scale=5.0, guidance_rescale=0.0, start_index: int = 0,
                 return_trajectory: bool = False) -> SampleResult:
    """Deterministic Euler sampling (s_churn = 0) with CFG from step ``start_index``, as diffusers'
    SDXL (refiner) pipelines loop: the network sees x / sqrt(sigma² + 1) and timesteps[i].

    ``x`` is the starting latent already at noise level sigmas[start_index] (scale pure noise by
    ``schedule.init_noise_sigma``; for img2img use ``euler_add_noise``).
    """
    b = x.shape[0]
    _check_tree_batch("cond", cond, b)
    n = schedule.num_inference_steps
    if not 0 <= start_index < n:
        raise InputError(f"euler_sample: start_index={start_index} must be in [0, {n})")

    def body(x, i):
        t = schedule.timesteps[i]
        xin = euler_scale_model_input(schedule, i, x)
        eps = guided_eps(eps_fn, x, t, cond, uncond, guidance_scale, guidance_rescale, model_input=xin)
        out = euler_step(schedule, i, x, eps.astype(x.dtype))
        return out.prev_sample, (out.prev_sample if return_trajectory else None)

    x, traj = jax.lax.scan(body, x, jnp.arange(start_index, n, dtype=jnp.int32))
    return SampleResult(x, traj)
