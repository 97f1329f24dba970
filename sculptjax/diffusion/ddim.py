"""DDIM sampling and DDIM inversion steps (Song et al. 2021), with diffusers' exact semantics.

Notation (DDIM paper, eq. 12 and 16):

    abar_t      ``alphas_cumprod[t]``;   abar_prev = abar at t - T//N, or ``final_alpha_cumprod``
                (1, or abar_0, by ``set_alpha_to_one``) when that index is negative
    x0_hat      = (x_t - sqrt(1 - abar_t) eps) / sqrt(abar_t)                     (eq. 12, "predicted x0")
    sigma_t(η)  = η sqrt((1 - abar_prev)/(1 - abar_t)) sqrt(1 - abar_t/abar_prev) (eq. 16)
    x_prev      = sqrt(abar_prev) x0_hat + sqrt(1 - abar_prev - sigma_t²) eps + sigma_t z

Inversion (diffusers' ``DDIMInverseScheduler``) runs the same deterministic update forward: at
step i it goes from t_src = min(t_i - T//N, T-1) (``initial_alpha_cumprod`` when negative) to
t_i = ``timesteps[i]`` (ascending), with x_next = sqrt(abar_{t_i}) x0_hat + sqrt(1 - abar_{t_i}) eps.

A schedule is a pytree of arrays plus static flags; the step functions are pure functions of
(schedule, step index i, x, model output) with ``i`` traceable, so they run inside ``lax.scan``.
The scheduler never calls the model.
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Float, Int

from sculptjax.diffusion.schedules import ScheduleConfig, alphas_cumprod_from_config, discrete_timesteps
from sculptjax.errors import ConfigError, InputError

__all__ = [
    "DDIMSchedule",
    "DDIMInverseSchedule",
    "StepOutput",
    "ddim_schedule",
    "ddim_inverse_schedule",
    "ddim_step",
    "ddim_inverse_step",
    "add_noise",
    "predict_x0_eps",
]


class StepOutput(NamedTuple):
    """``prev_sample``: x at the next timestep of the loop; ``pred_original_sample``: x0_hat."""

    prev_sample: jax.Array
    pred_original_sample: jax.Array


@struct.dataclass
class DDIMSchedule:
    """DDIM sampling schedule: N descending timesteps over a T-step training schedule.

    alphas_cumprod (T,) float32; timesteps (N,) int32, descending; final_alpha_cumprod () float32.
    """

    alphas_cumprod: Float[Array, "T"]
    timesteps: Int[Array, "N"]
    final_alpha_cumprod: Float[Array, ""]
    step_ratio: int = struct.field(pytree_node=False)
    prediction_type: str = struct.field(pytree_node=False, default="epsilon")
    clip_sample: bool = struct.field(pytree_node=False, default=False)
    clip_sample_range: float = struct.field(pytree_node=False, default=1.0)
    thresholding: bool = struct.field(pytree_node=False, default=False)
    dynamic_thresholding_ratio: float = struct.field(pytree_node=False, default=0.995)
    sample_max_value: float = struct.field(pytree_node=False, default=1.0)

    @property
    def num_inference_steps(self) -> int:
        return int(self.timesteps.shape[0])


@struct.dataclass
class DDIMInverseSchedule:
    """DDIM inversion schedule: N ascending timesteps; initial_alpha_cumprod () for t_src < 0."""

    alphas_cumprod: Float[Array, "T"]
    timesteps: Int[Array, "N"]
    initial_alpha_cumprod: Float[Array, ""]
    step_ratio: int = struct.field(pytree_node=False)
    prediction_type: str = struct.field(pytree_node=False, default="epsilon")
    clip_sample: bool = struct.field(pytree_node=False, default=False)
    clip_sample_range: float = struct.field(pytree_node=False, default=1.0)

    @property
    def num_inference_steps(self) -> int:
        return int(self.timesteps.shape[0])


def ddim_schedule(cfg: ScheduleConfig, num_inference_steps: int) -> DDIMSchedule:
    """``DDIMScheduler(**cfg).set_timesteps(N)`` as a pytree."""
    ac = alphas_cumprod_from_config(cfg)
    ts = discrete_timesteps(cfg, num_inference_steps, descending=True)
    final = np.float32(1.0) if cfg.set_alpha_to_one else ac[0]
    return DDIMSchedule(
        alphas_cumprod=jnp.asarray(ac), timesteps=jnp.asarray(ts, jnp.int32),
        final_alpha_cumprod=jnp.asarray(final, jnp.float32),
        step_ratio=cfg.num_train_timesteps // int(num_inference_steps), prediction_type=cfg.prediction_type,
        clip_sample=cfg.clip_sample, clip_sample_range=float(cfg.clip_sample_range),
        thresholding=cfg.thresholding, dynamic_thresholding_ratio=float(cfg.dynamic_thresholding_ratio),
        sample_max_value=float(cfg.sample_max_value))


def ddim_inverse_schedule(cfg: ScheduleConfig, num_inference_steps: int) -> DDIMInverseSchedule:
    """``DDIMInverseScheduler(**cfg).set_timesteps(N)`` as a pytree (ascending timesteps)."""
    if cfg.thresholding:
        raise ConfigError("DDIM inversion does not support thresholding=True (diffusers' DDIMInverseScheduler "
                          "has no thresholding either)")
    ac = alphas_cumprod_from_config(cfg)
    ts = discrete_timesteps(cfg, num_inference_steps, descending=False)
    init = np.float32(1.0) if cfg.set_alpha_to_one else ac[0]
    return DDIMInverseSchedule(
        alphas_cumprod=jnp.asarray(ac), timesteps=jnp.asarray(ts, jnp.int32),
        initial_alpha_cumprod=jnp.asarray(init, jnp.float32),
        step_ratio=cfg.num_train_timesteps // int(num_inference_steps), prediction_type=cfg.prediction_type,
        clip_sample=cfg.clip_sample, clip_sample_range=float(cfg.clip_sample_range))


def predict_x0_eps(prediction_type: str, x: jax.Array, model_output: jax.Array, abar_t: jax.Array):
    """(x0_hat, eps_hat) from a model output of the given parameterisation (DDIM eq. 12)."""
    a = jnp.asarray(abar_t, jnp.float32)
    b = 1 - a
    if prediction_type == "epsilon":
        return (x - b ** 0.5 * model_output) / a ** 0.5, model_output
    if prediction_type == "sample":
        return model_output, (x - a ** 0.5 * model_output) / b ** 0.5
    if prediction_type == "v_prediction":
        return a ** 0.5 * x - b ** 0.5 * model_output, a ** 0.5 * model_output + b ** 0.5 * x
    raise ConfigError(f"prediction_type {prediction_type!r} must be 'epsilon', 'sample' or 'v_prediction'")


def _threshold(x0: jax.Array, ratio: float, max_value: float) -> jax.Array:
    """Imagen's dynamic thresholding (Saharia et al. 2022, sec. 2.3) per batch element."""
    b = x0.shape[0]
    flat = x0.reshape(b, -1)
    s = jnp.quantile(jnp.abs(flat), ratio, axis=1)
    s = jnp.clip(s, 1.0, max_value)[:, None]
    return (jnp.clip(flat, -s, s) / s).reshape(x0.shape)


def _abar(ac, t, fallback):
    """abar at integer timestep t, or ``fallback`` where t < 0 (t traced)."""
    return jnp.where(t >= 0, ac[jnp.clip(t, 0, ac.shape[0] - 1)], fallback)


def ddim_step(schedule: DDIMSchedule, i, x: Float[Array, "*B"], model_output: Float[Array, "*B"], *,
              eta=0.0, noise: Optional[jax.Array] = None, use_clipped_model_output: bool = False) -> StepOutput:
    """One DDIM update x_t -> x_{t - T//N} at step index ``i`` (t = timesteps[i]); DDIM eq. 12/16.

    x, model_output: any shape (e.g. B H W C latents). eta (traced): 0 is deterministic DDIM;
    when eta may be non-zero pass ``noise`` (standard normal, x's shape), diffusers'
    ``variance_noise``. Returns StepOutput(prev_sample, pred_original_sample), each x's shape.
    """
    if model_output.shape != x.shape:
        raise InputError(f"ddim_step: model output shape {model_output.shape} differs from sample {x.shape}")
    dtype = x.dtype
    x, model_output = x.astype(jnp.float32), model_output.astype(jnp.float32)
    t = schedule.timesteps[i]
    prev_t = t - schedule.step_ratio
    ac = schedule.alphas_cumprod
    abar_t = ac[t]
    abar_prev = _abar(ac, prev_t, schedule.final_alpha_cumprod)
    x0, eps = predict_x0_eps(schedule.prediction_type, x, model_output, abar_t)
    if schedule.thresholding:
        x0 = _threshold(x0, schedule.dynamic_thresholding_ratio, schedule.sample_max_value)
    elif schedule.clip_sample:
        x0 = jnp.clip(x0, -schedule.clip_sample_range, schedule.clip_sample_range)
    beta_t, beta_prev = 1 - abar_t, 1 - abar_prev
    variance = (beta_prev / beta_t) * (1 - abar_t / abar_prev)
    std = jnp.asarray(eta, jnp.float32) * variance ** 0.5
    if use_clipped_model_output:
        eps = (x - abar_t ** 0.5 * x0) / beta_t ** 0.5
    direction = (1 - abar_prev - std ** 2) ** 0.5 * eps
    prev = abar_prev ** 0.5 * x0 + direction
    if noise is not None:
        if noise.shape != x.shape:
            raise InputError(f"ddim_step: noise shape {noise.shape} differs from sample {x.shape}")
        prev = prev + std * noise.astype(jnp.float32)
    elif not (isinstance(eta, (int, float)) and eta == 0):
        raise InputError("ddim_step: eta may be non-zero but no `noise` was given; draw it with "
                         "jax.random.normal(key, x.shape) and pass it (or pass eta=0.0)")
    return StepOutput(prev.astype(dtype), x0.astype(dtype))


def ddim_inverse_step(schedule: DDIMInverseSchedule, i, x: Float[Array, "*B"],
                      model_output: Float[Array, "*B"]) -> StepOutput:
    """One DDIM inversion update toward noise, ending at t = timesteps[i] (ascending).

    Diffusers' ``DDIMInverseScheduler.step(model_output, timesteps[i], x)``: the model output is
    usually evaluated at timesteps[i] by the caller (as diffusers' pipelines do). Returns
    StepOutput(next sample at timesteps[i], x0_hat).
    """
    if model_output.shape != x.shape:
        raise InputError(f"ddim_inverse_step: model output shape {model_output.shape} differs from {x.shape}")
    dtype = x.dtype
    x, model_output = x.astype(jnp.float32), model_output.astype(jnp.float32)
    t_to = schedule.timesteps[i]
    ac = schedule.alphas_cumprod
    t_src = jnp.minimum(t_to - schedule.step_ratio, ac.shape[0] - 1)
    abar_t = _abar(ac, t_src, schedule.initial_alpha_cumprod)
    abar_next = ac[t_to]
    x0, eps = predict_x0_eps(schedule.prediction_type, x, model_output, abar_t)
    if schedule.clip_sample:
        x0 = jnp.clip(x0, -schedule.clip_sample_range, schedule.clip_sample_range)
    nxt = abar_next ** 0.5 * x0 + (1 - abar_next) ** 0.5 * eps
    return StepOutput(nxt.astype(dtype), x0.astype(dtype))


def add_noise(alphas_cumprod: Float[Array, "T"], x0: jax.Array, noise: jax.Array, t) -> jax.Array:
    """Forward process q(x_t | x_0) = sqrt(abar_t) x0 + sqrt(1 - abar_t) noise (DDPM eq. 4).

    ``t``: integer timestep, scalar or (B,) for a leading batch axis of x0.
    """
    a = alphas_cumprod[jnp.asarray(t)].astype(x0.dtype)
    a = a.reshape(a.shape + (1,) * (x0.ndim - a.ndim))
    return a ** 0.5 * x0 + (1 - a) ** 0.5 * noise
