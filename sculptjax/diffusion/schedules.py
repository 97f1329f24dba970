"""Noise schedules of discrete-time diffusion models, with diffusers' exact semantics.

Notation (DDPM, Ho et al. 2020; DDIM, Song et al. 2021):

    T         number of training timesteps (``num_train_timesteps``, 1000 for SD/SDXL)
    beta_t    per-step noise variance, t = 0 .. T-1
    abar_t    ``alphas_cumprod[t]`` = prod_{s<=t} (1 - beta_s)           (DDPM eq. 4)
    x_t       = sqrt(abar_t) x_0 + sqrt(1 - abar_t) eps                   (DDPM eq. 4)
    sigma_t   = sqrt((1 - abar_t) / abar_t)   (the Karras/EDM noise level the Euler sampler uses)

A ``ScheduleConfig`` is what a diffusers ``scheduler_config.json`` says; it is read once, in
numpy (float64 then cast to float32, as diffusers' float32 torch tensors are within an ulp), into
arrays that the pure step functions in ``ddim.py`` and ``euler.py`` index with a traced step index.
Timesteps are computed exactly as diffusers' ``set_timesteps`` computes them (integers, or float32
for Euler), so they are bit-identical.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Mapping, Optional

import numpy as np

from sculptjax.errors import ConfigError
from sculptjax.io.config_json import read_config_json

__all__ = [
    "ScheduleConfig",
    "load_schedule_config",
    "betas_from_config",
    "alphas_cumprod_from_config",
    "discrete_timesteps",
]

_SPACINGS = ("leading", "trailing", "linspace")
_PREDICTIONS = ("epsilon", "sample", "v_prediction")
_BETA_SCHEDULES = ("linear", "scaled_linear", "squaredcos_cap_v2")

@dataclasses.dataclass(frozen=True)
class ScheduleConfig:
    """The fields of a diffusers DDIM / DDIMInverse / EulerDiscrete scheduler config.

    Defaults are diffusers' class defaults. ``from_dict`` reads a ``scheduler_config.json`` dict
    (other schedulers' keys are ignored, as diffusers' ``from_config`` ignores them; a known key
    with a wrong type raises ConfigError naming it).
    """

    num_train_timesteps: int = 1000
    beta_start: float = 0.0001
    beta_end: float = 0.02
    beta_schedule: str = "linear"
    trained_betas: Optional[tuple] = None
    prediction_type: str = "epsilon"
    clip_sample: bool = True
    clip_sample_range: float = 1.0
    set_alpha_to_one: bool = True
    steps_offset: int = 0
    timestep_spacing: str = "leading"
    rescale_betas_zero_snr: bool = False
    thresholding: bool = False
    dynamic_thresholding_ratio: float = 0.995
    sample_max_value: float = 1.0
    # Euler discrete only
    interpolation_type: str = "linear"
    use_karras_sigmas: bool = False
    final_sigmas_type: str = "zero"
    timestep_type: str = "discrete"
    sigma_min: Optional[float] = None
    sigma_max: Optional[float] = None

    def __post_init__(self):
        if self.beta_schedule not in _BETA_SCHEDULES and self.trained_betas is None:
            raise ConfigError(f"scheduler beta_schedule={self.beta_schedule!r} is not one of {_BETA_SCHEDULES}")
        if self.prediction_type not in _PREDICTIONS:
            raise ConfigError(f"scheduler prediction_type={self.prediction_type!r} is not one of {_PREDICTIONS}")
        if self.timestep_spacing not in _SPACINGS:
            raise ConfigError(f"scheduler timestep_spacing={self.timestep_spacing!r} is not one of {_SPACINGS}")
        if self.interpolation_type not in ("linear", "log_linear"):
            raise ConfigError(f"scheduler interpolation_type={self.interpolation_type!r} is not 'linear' or "
                              "'log_linear'")
        if self.final_sigmas_type not in ("zero", "sigma_min"):
            raise ConfigError(f"scheduler final_sigmas_type={self.final_sigmas_type!r} is not 'zero' or 'sigma_min'")
        if self.timestep_type not in ("discrete", "continuous"):
            raise ConfigError(f"scheduler timestep_type={self.timestep_type!r} is not 'discrete' or 'continuous'")
        if self.num_train_timesteps < 1:
            raise ConfigError(f"scheduler num_train_timesteps={self.num_train_timesteps} must be positive")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "scheduler config") -> "ScheduleConfig":
        """Build from a diffusers config dict; ``source`` names the file in error messages."""
        if d.get("use_exponential_sigmas") or d.get("use_beta_sigmas"):
            raise ConfigError(f"{source}: use_exponential_sigmas / use_beta_sigmas are not supported by "
                              "sculptjax's Euler scheduler; use use_karras_sigmas or the default sigmas")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        kw = {}
        for k, v in d.items():
            if k not in fields:
                continue  # other schedulers' keys and bookkeeping: diffusers' from_config ignores them too
            if k == "trained_betas":
                kw[k] = None if v is None else tuple(float(b) for b in v)
                continue
            if k in ("sigma_min", "sigma_max"):
                if v is not None and (not isinstance(v, (int, float)) or isinstance(v, bool)):
                    raise ConfigError(f"{source}: key {k!r} should be a number or null, got {v!r}")
                kw[k] = None if v is None else float(v)
                continue
            want = type(fields[k].default)
            if v is None and want is bool:
                v = False  # diffusers writes use_karras_sigmas: null
            if want is float and isinstance(v, int) and not isinstance(v, bool):
                v = float(v)
            if not isinstance(v, want) or (want is not bool and isinstance(v, bool)):
                raise ConfigError(f"{source}: key {k!r} should be {want.__name__}, got {v!r}")
            kw[k] = v
        return cls(**kw)


def load_schedule_config(path) -> ScheduleConfig:
    """Read ``scheduler_config.json`` (a file, or a folder holding one) into a ScheduleConfig."""
    p = Path(path)
    if p.is_dir():
        p = p / "scheduler_config.json"
    return ScheduleConfig.from_dict(read_config_json(p, "scheduler config"), source=str(p))


def _betas_for_alpha_bar(n: int, max_beta: float = 0.999) -> np.ndarray:
    """Glide's cosine schedule (Nichol & Dhariwal 2021, eq. 17), as diffusers discretises it."""
    f = lambda t: math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2  # noqa: E731
    return np.array([min(1 - f((i + 1) / n) / f(i / n), max_beta) for i in range(n)], dtype=np.float64)


def _rescale_zero_terminal_snr(betas: np.ndarray) -> np.ndarray:
    """Lin et al. 2024, Algorithm 1: shift/scale sqrt(abar) so the last step has zero SNR."""
    abar_sqrt = np.sqrt(np.cumprod(1.0 - betas))
    a0, aT = abar_sqrt[0], abar_sqrt[-1]
    abar_sqrt = (abar_sqrt - aT) * (a0 / (a0 - aT))
    abar = abar_sqrt ** 2
    alphas = np.concatenate([abar[:1], abar[1:] / abar[:-1]])
    return 1.0 - alphas


def betas_from_config(cfg: ScheduleConfig) -> np.ndarray:
    """beta_t, shape (T,), float64 (diffusers computes the same values in float32)."""
    T = cfg.num_train_timesteps
    if cfg.trained_betas is not None:
        betas = np.asarray(cfg.trained_betas, dtype=np.float32).astype(np.float64)
        if betas.shape != (T,):
            raise ConfigError(f"trained_betas has {betas.shape[0]} entries, num_train_timesteps is {T}")
    elif cfg.beta_schedule == "linear":
        betas = np.linspace(cfg.beta_start, cfg.beta_end, T, dtype=np.float64)
    elif cfg.beta_schedule == "scaled_linear":
        betas = np.linspace(cfg.beta_start ** 0.5, cfg.beta_end ** 0.5, T, dtype=np.float64) ** 2
    else:
        betas = _betas_for_alpha_bar(T)
    if cfg.rescale_betas_zero_snr:
        betas = _rescale_zero_terminal_snr(betas)
    return betas


def alphas_cumprod_from_config(cfg: ScheduleConfig) -> np.ndarray:
    """abar_t = prod_{s<=t}(1 - beta_s), shape (T,), float32."""
    return np.cumprod(1.0 - betas_from_config(cfg)).astype(np.float32)


def discrete_timesteps(cfg: ScheduleConfig, num_inference_steps: int, *, descending: bool = True,
                       dtype=np.int64) -> np.ndarray:
    """The N inference timesteps diffusers' ``set_timesteps`` gives, shape (N,).

    'leading': (arange(N) * (T // N)) + steps_offset; 'trailing': round(arange(T, 0, -T/N)) - 1;
    'linspace': round(linspace(0, T-1, N)). ``descending=False`` gives DDIMInverseScheduler's order
    (which has no 'linspace'). ``dtype=np.float32`` reproduces EulerDiscreteScheduler, whose
    'linspace' timesteps are not rounded.
    """
    T = cfg.num_train_timesteps
    N = int(num_inference_steps)
    if not 1 <= N <= T:
        raise ConfigError(f"num_inference_steps={N} must be between 1 and num_train_timesteps={T}")
    sp = cfg.timestep_spacing
    if sp == "linspace":
        if not descending:
            raise ConfigError("DDIM inversion supports timestep_spacing 'leading' or 'trailing', not 'linspace'")
        if dtype == np.float32:
            return np.linspace(0, T - 1, N, dtype=np.float32)[::-1].copy()
        return np.linspace(0, T - 1, N).round()[::-1].copy().astype(np.int64)
    if sp == "leading":
        ts = (np.arange(0, N) * (T // N)).round().astype(dtype) + cfg.steps_offset
        ts = ts.astype(dtype)
        return ts[::-1].copy() if descending else ts.copy()
    ts = (np.round(np.arange(T, 0, -T / N)).astype(dtype) - 1).astype(dtype)  # trailing: born descending
    return ts.copy() if descending else ts[::-1].copy()

