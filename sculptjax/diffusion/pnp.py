"""Plug-and-Play sampling with explicit feature / self-attention injection (Algorithm 1, l. 5-12).

Notation (Image Sculpting, Alg. 1; Tumanyan et al. 2023, PnP):

    t_i          descending DDIM timesteps, i = 0 .. N-1; T = num_train_timesteps (1000)
    z^src_{t_i}  the source stream: the inverted latents replayed (``source_latents[N-1-i]``)
    z_{t_i}      the target latent; starts at z_T = z^src_{t_{N-1}} (the official ``use_ddim_init``)
    tau_f        feature injection (``conv2`` outputs of the chosen resnets) while t_i > tau_f T
    tau_A        self-attention injection (q, k of the chosen ``attn1``) while t_i > tau_A T
    g            classifier-free guidance scale:  eps = eps_u + g (eps_c - eps_u)
    s_c          ControlNet conditioning scale (depth of the *deformed* mesh, not estimated)

Each step is ONE UNet call (and one ControlNet call) on the batch ``[source, uncond, cond]``: the
UNet copies the source stream's tensors into the two target streams at the injection sites (see
``sculptjax.models.injection``), then the target latent takes a DDIM step with the guided eps and,
with a blend-in, is composited with the noised background (``blend.py``).

tau_f, tau_A, g and s_c are traced: a sweep reuses one compilation and a grid of them ``vmap``s.
Note the convention: with the paper's "inject while t > tau T", tau = 0 injects at every step
(timesteps are >= 1 with SDXL's ``steps_offset=1``) and tau = 1 at none. The official code's
``conv_injection_t = 0.8`` is tau_f = 0.2: features are injected for the first 80 % of the steps.

Model functions (no model objects):

    unet_fn(x (B,h,w,C), t () int32, cond, *, down_residuals, mid_residual, injection) -> eps (B,h,w,C)
    control_fn(x (B,h,w,C), t, cond, control_image (B,H,W,3), scale ()) -> (down_residuals, mid_residual)

``cond`` is any pytree with leading batch axis B (text embeddings, SDXL pooled embeddings and
time ids); ``make_pnp_cond`` stacks the three streams' conditions.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Float

from sculptjax.diffusion.blend import blend_in
from sculptjax.diffusion.ddim import DDIMSchedule, ddim_step
from sculptjax.errors import InputError
from sculptjax.models.injection import Injection, InjectionPlan

__all__ = [
    "BlendIn",
    "PnPResult",
    "pnp_sample",
    "make_pnp_cond",
    "injection_gates",
    "controlled_eps_fn",
    "UNetFn",
    "ControlFn",
]

UNetFn = Callable[..., Float[Array, "B h w C"]]
ControlFn = Callable[..., Any]


class BlendIn(NamedTuple):
    """Background blend-in inputs: ``mask`` (h, w) latent-size blend mask (1 = keep the sample),
    ``bg_latent`` (h, w, C) latent of the inpainted background, ``key`` the PRNG key of its noise."""

    mask: Float[Array, "h w"]
    bg_latent: Float[Array, "h w C"]
    key: jax.Array


class PnPResult(NamedTuple):
    """``latent`` (h, w, C): the target latent after the last step run; ``trajectory``
    (n, h, w, C): the target latent after each step (None unless requested)."""

    latent: Float[Array, "h w C"]
    trajectory: Optional[Float[Array, "n h w C"]]


def make_pnp_cond(source_cond: Any, uncond: Any, cond: Any) -> Any:
    """Stack three conditioning pytrees (each with leading axis 1) into the [source, uncond, cond]
    batch of 3 the PnP UNet call takes."""
    return jax.tree_util.tree_map(lambda a, b, c: jnp.concatenate([a, b, c], axis=0), source_cond, uncond, cond)


def injection_gates(t, tau_f, tau_A, num_train_timesteps: int):
    """(inject features?, inject self-attention?) at timestep t: t > tau_f T and t > tau_A T."""
    tt = jnp.asarray(t, jnp.float32)
    T = jnp.float32(num_train_timesteps)
    return tt > jnp.asarray(tau_f, jnp.float32) * T, tt > jnp.asarray(tau_A, jnp.float32) * T


def controlled_eps_fn(unet_fn: UNetFn, control_fn: Optional[ControlFn], control_image: Optional[jax.Array],
                      control_scale) -> Callable:
    """eps_fn(x, t, cond, injection=None) = unet_fn with the ControlNet residuals added (or not).

    ``control_image`` (1, H, W, 3) is broadcast to the batch of each call. With ``control_fn``
    None the UNet runs without control (the "no depth control" ablation).
    """

    def eps_fn(x, t, cond, injection=None):
        if control_fn is None:
            return unet_fn(x, t, cond, injection=injection)
        img = jnp.broadcast_to(control_image, (x.shape[0],) + control_image.shape[1:])
        down, mid = control_fn(x, t, cond, img, control_scale)
        return unet_fn(x, t, cond, down_residuals=down, mid_residual=mid, injection=injection)

    return eps_fn


def pnp_sample(eps_fn: Callable, schedule: DDIMSchedule, source_latents: Float[Array, "N h w C"], cond: Any, *,
               plan: InjectionPlan, tau_f=0.2, tau_A=0.5, guidance_scale=5.0,
               x_T: Optional[Float[Array, "h w C"]] = None, blend: Optional[BlendIn] = None,
               num_steps: Optional[int] = None, return_trajectory: bool = False) -> PnPResult:
    """PnP DDIM sampling of one image (Image Sculpting, Algorithm 1).

    Args:
        eps_fn: ``eps_fn(x (3,h,w,C), t, cond, injection)`` (``controlled_eps_fn`` builds it).
        schedule: DDIM schedule of N descending timesteps.
        source_latents: (N, h, w, C) inverted latents, ascending noise (``ddim_invert``'s output).
        cond: [source, uncond, cond] conditioning pytree, leading axis 3 (``make_pnp_cond``).
        plan: the injection sites (static; ``plan.n_streams`` must be 3, source 0, targets (1, 2)).
        tau_f, tau_A: injection thresholds in [0, 1] (traced).
        guidance_scale: CFG scale g (traced).
        x_T: target start latent (h, w, C); default the last inverted latent.
        blend: background blend-in; None disables it.
        num_steps: run steps 0 .. num_steps-1 only (static; the refiner takes over after).
        return_trajectory: also return the target latent after every step.

    Returns:
        PnPResult(latent (h, w, C), trajectory (num_steps, h, w, C) or None).
    """
    N = schedule.num_inference_steps
    if source_latents.ndim != 4 or source_latents.shape[0] != N:
        raise InputError(f"pnp_sample: source_latents must be (N={N}, h, w, C), got {source_latents.shape}")
    if (plan.n_streams, plan.source, tuple(plan.targets)) != (3, 0, (1, 2)):
        raise InputError("pnp_sample needs the [source, uncond, cond] layout: InjectionPlan(n_streams=3, "
                         f"source=0, targets=(1, 2)); got n_streams={plan.n_streams}, source={plan.source}, "
                         f"targets={plan.targets}")
    for leaf in jax.tree_util.tree_leaves(cond):
        if leaf.shape[:1] != (3,):
            raise InputError(f"pnp_sample: cond leaves need leading axis 3 ([source, uncond, cond]), got {leaf.shape}")
    n = N if num_steps is None else int(num_steps)
    if not 1 <= n <= N:
        raise InputError(f"pnp_sample: num_steps={num_steps} must be in 1..{N}")
    if blend is not None and (blend.mask.shape != source_latents.shape[1:3]
                              or blend.bg_latent.shape != source_latents.shape[1:]):
        raise InputError(f"pnp_sample: blend mask {blend.mask.shape} / background latent {blend.bg_latent.shape} "
                         f"do not match latents {source_latents.shape[1:]}")
    T = int(schedule.alphas_cumprod.shape[0])
    z = source_latents[-1] if x_T is None else jnp.asarray(x_T, source_latents.dtype)
    g = jnp.asarray(guidance_scale, jnp.float32)

    def body(z, i):
        t = schedule.timesteps[i]
        f_on, a_on = injection_gates(t, tau_f, tau_A, T)
        src = source_latents[N - 1 - i]
        x = jnp.stack([src, z, z])
        eps = eps_fn(x, t, cond, Injection(plan, f_on, a_on))
        eps = eps.astype(jnp.float32)  # the CFG combination is float32 whatever the UNet's dtype
        e = eps[1] + g * (eps[2] - eps[1])
        z_new = ddim_step(schedule, i, z, e.astype(z.dtype)).prev_sample
        if blend is not None:
            prev_t = t - schedule.step_ratio
            a_prev = jnp.where(prev_t >= 0, schedule.alphas_cumprod[jnp.maximum(prev_t, 0)],
                               schedule.final_alpha_cumprod)
            a_prev = jnp.where(i == N - 1, jnp.float32(1.0), a_prev)  # the last step lands on the clean latent
            z_new = blend_in(z_new, blend.bg_latent, blend.mask, a_prev, jax.random.fold_in(blend.key, i))
        return z_new, (z_new if return_trajectory else None)

    z, traj = lax.scan(body, z, jnp.arange(n, dtype=jnp.int32))
    return PnPResult(z, traj)
