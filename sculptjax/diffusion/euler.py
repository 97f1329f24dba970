"""Euler discrete sampler (Karras et al. 2022, Algorithm 2), as diffusers' EulerDiscreteScheduler.

The SDXL refiner ships this scheduler. Notation (Karras et al. 2022, "EDM"):

    sigma_t    = sqrt((1 - abar_t)/abar_t); the latent is x = x0 + sigma eps, so the model input is
               scaled by 1/sqrt(sigma² + 1) (``euler_scale_model_input``) to look like x_t of DDPM
    gamma      = min(s_churn/N, sqrt2 - 1) if s_tmin <= sigma <= s_tmax else 0;  sigma_hat = sigma (1 + gamma)
    x0_hat     = x - sigma_hat eps   (epsilon),  eps·(-sigma/sqrt(sigma²+1)) + x/(sigma²+1)  (v-prediction)
    x_next     = x + (x - x0_hat)/sigma_hat · (sigma_{i+1} - sigma_hat)        (Algorithm 2, line 8)

Sigmas are interpolated at the (float) timesteps by ``interpolation_type`` and optionally
re-spaced as Karras et al. eq. 5 (rho = 7), exactly as diffusers does (numpy, float32 results).
"""

from __future__ import annotations

import math
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Float

from sculptjax.diffusion.ddim import StepOutput
from sculptjax.diffusion.schedules import ScheduleConfig, alphas_cumprod_from_config, discrete_timesteps
from sculptjax.errors import ConfigError, InputError

__all__ = ["EulerSchedule", "euler_schedule", "euler_step", "euler_scale_model_input", "euler_add_noise"]


@struct.dataclass
class EulerSchedule:
    """sigmas (N+1,) float32 (last is 0 or sigma_min); timesteps (N,) float32 (what the UNet gets);
    init_noise_sigma () float32 (the std of the initial latent)."""

    sigmas: Float[Array, "N1"]
    timesteps: Float[Array, "N"]
    init_noise_sigma: Float[Array, ""]
    prediction_type: str = struct.field(pytree_node=False, default="epsilon")

    @property
    def num_inference_steps(self) -> int:
        return int(self.timesteps.shape[0])


def _sigma_to_t(sigma: np.ndarray, log_sigmas: np.ndarray) -> np.ndarray:
    """Fractional timestep of each sigma by linear interpolation in log sigma (diffusers' rule)."""
    log_sigma = np.log(np.maximum(sigma, 1e-10))
    dists = log_sigma - log_sigmas[:, np.newaxis]
    low_idx = np.cumsum((dists >= 0), axis=0).argmax(axis=0).clip(max=log_sigmas.shape[0] - 2)
    high_idx = low_idx + 1
    low, high = log_sigmas[low_idx], log_sigmas[high_idx]
    w = np.clip((low - log_sigma) / (low - high), 0, 1)
    return ((1 - w) * low_idx + w * high_idx).reshape(sigma.shape)


def euler_schedule(cfg: ScheduleConfig, num_inference_steps: int) -> EulerSchedule:
    """``EulerDiscreteScheduler(**cfg).set_timesteps(N)`` as a pytree."""
    if cfg.timestep_type == "continuous" and cfg.prediction_type == "v_prediction":
        raise ConfigError("Euler: timestep_type='continuous' with v_prediction is not supported")
    ac = alphas_cumprod_from_config(cfg)
    N = int(num_inference_steps)
    ts = discrete_timesteps(cfg, N, descending=True, dtype=np.float32)
    base = ((1 - ac) / ac) ** 0.5  # float32, as diffusers' float32 tensor arithmetic
    log_sigmas = np.log(base)
    if cfg.interpolation_type == "linear":
        sigmas = np.interp(ts, np.arange(0, len(base)), base)
    else:
        sigmas = np.exp(np.linspace(np.log(base[-1]), np.log(base[0]), N + 1, dtype=np.float32))
    if cfg.use_karras_sigmas:
        smin = cfg.sigma_min if cfg.sigma_min is not None else float(sigmas[-1])
        smax = cfg.sigma_max if cfg.sigma_max is not None else float(sigmas[0])
        rho = 7.0
        ramp = np.linspace(0, 1, N)
        sigmas = (smax ** (1 / rho) + ramp * (smin ** (1 / rho) - smax ** (1 / rho))) ** rho
        ts = np.array([_sigma_to_t(s, log_sigmas) for s in sigmas])
    last = float(((1 - ac[0]) / ac[0]) ** 0.5) if cfg.final_sigmas_type == "sigma_min" else 0.0
    sigmas = np.concatenate([sigmas, [last]]).astype(np.float32)
    smax = float(sigmas.max())
    init = smax if cfg.timestep_spacing in ("linspace", "trailing") else (smax ** 2 + 1) ** 0.5
    return EulerSchedule(sigmas=jnp.asarray(sigmas), timesteps=jnp.asarray(ts.astype(np.float32)),
                         init_noise_sigma=jnp.asarray(init, jnp.float32), prediction_type=cfg.prediction_type)


def euler_scale_model_input(schedule: EulerSchedule, i, x: jax.Array) -> jax.Array:
    """The UNet input at step i: x / sqrt(sigma_i² + 1), x's shape and dtype."""
    s = schedule.sigmas[i]
    return (x.astype(jnp.float32) / (s ** 2 + 1) ** 0.5).astype(x.dtype)


def euler_step(schedule: EulerSchedule, i, x: Float[Array, "*B"], model_output: Float[Array, "*B"], *,
               s_churn=0.0, s_tmin=0.0, s_tmax=math.inf, s_noise=1.0,
               noise: Optional[jax.Array] = None) -> StepOutput:
    """One Euler step sigma_i -> sigma_{i+1} (Karras et al. 2022, Algorithm 2); ``i`` traceable.

    x, model_output: any shape. With s_churn > 0 (stochastic sampling) pass ``noise``, a standard
    normal of x's shape. Returns StepOutput(prev_sample, pred_original_sample).
    """
    if model_output.shape != x.shape:
        raise InputError(f"euler_step: model output shape {model_output.shape} differs from sample {x.shape}")
    dtype = x.dtype
    x = x.astype(jnp.float32)
    mo = model_output.astype(jnp.float32)
    sigma = schedule.sigmas[i]
    n = schedule.sigmas.shape[0] - 1
    gamma = jnp.where((s_tmin <= sigma) & (sigma <= s_tmax),
                      jnp.minimum(jnp.asarray(s_churn, jnp.float32) / n, 2 ** 0.5 - 1), 0.0)
    sigma_hat = sigma * (gamma + 1)
    if noise is not None:
        if noise.shape != x.shape:
            raise InputError(f"euler_step: noise shape {noise.shape} differs from sample {x.shape}")
        x = x + jnp.where(gamma > 0, 1.0, 0.0) * noise.astype(jnp.float32) * s_noise * \
            jnp.maximum(sigma_hat ** 2 - sigma ** 2, 0.0) ** 0.5
    elif not (isinstance(s_churn, (int, float)) and s_churn == 0):
        raise InputError("euler_step: s_churn may be non-zero but no `noise` was given; pass "
                         "noise=jax.random.normal(key, x.shape) (or s_churn=0.0)")
    pt = schedule.prediction_type
    if pt in ("sample", "original_sample"):
        x0 = mo
    elif pt == "epsilon":
        x0 = x - sigma_hat * mo
    elif pt == "v_prediction":
        x0 = mo * (-sigma / (sigma ** 2 + 1) ** 0.5) + x / (sigma ** 2 + 1)
    else:
        raise ConfigError(f"Euler prediction_type {pt!r} must be 'epsilon', 'sample' or 'v_prediction'")
    derivative = (x - x0) / sigma_hat
    dt = schedule.sigmas[i + 1] - sigma_hat
    return StepOutput((x + derivative * dt).astype(dtype), x0.astype(dtype))


def euler_add_noise(schedule: EulerSchedule, i, x0: jax.Array, noise: jax.Array) -> jax.Array:
    """x = x0 + sigma_i noise: the latent an img2img/refiner loop starting at step i begins from."""
    return (x0.astype(jnp.float32) + schedule.sigmas[i] * noise.astype(jnp.float32)).astype(x0.dtype)
