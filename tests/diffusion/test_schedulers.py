"""DDIM, DDIM inversion and Euler schedules/steps against diffusers' schedulers (torch, CPU)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch
from diffusers import DDIMInverseScheduler, DDIMScheduler, EulerDiscreteScheduler

from sculptjax.diffusion import (ScheduleConfig, add_noise, ddim_inverse_schedule, ddim_inverse_step, ddim_schedule,
                                 ddim_step, euler_add_noise, euler_scale_model_input, euler_schedule, euler_step,
                                 load_schedule_config)
from sculptjax.errors import ConfigError, InputError

# SDXL base's scheduler_config.json (an EulerDiscreteScheduler config; the official Image
# Sculpting code builds a DDIMScheduler from it), and variants covering every spacing/flag.
SDXL = dict(beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear", clip_sample=False,
            set_alpha_to_one=False, steps_offset=1, timestep_spacing="leading", prediction_type="epsilon",
            num_train_timesteps=1000)
CONFIGS = {
    "sdxl": SDXL,
    "trailing_v": dict(SDXL, timestep_spacing="trailing", prediction_type="v_prediction", set_alpha_to_one=True),
    "linspace_clip": dict(beta_schedule="linear", clip_sample=True, clip_sample_range=0.5, timestep_spacing="linspace"),
    "cosine_sample": dict(beta_schedule="squaredcos_cap_v2", prediction_type="sample", steps_offset=1, clip_sample=False,
                          set_alpha_to_one=False),
    "zero_snr_trailing": dict(SDXL, rescale_betas_zero_snr=True, timestep_spacing="trailing", prediction_type="v_prediction"),
}


def _rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-12))


@pytest.mark.parametrize("name", list(CONFIGS))
@pytest.mark.parametrize("n", [50, 100])
def test_ddim_timesteps_identical(name, n):
    cfg = CONFIGS[name]
    ref = DDIMScheduler(**cfg)
    ref.set_timesteps(n)
    ours = ddim_schedule(ScheduleConfig.from_dict(cfg), n)
    np.testing.assert_array_equal(np.asarray(ours.timesteps), ref.timesteps.numpy())
    np.testing.assert_allclose(np.asarray(ours.alphas_cumprod), ref.alphas_cumprod.numpy(), rtol=2e-6, atol=1e-9)
    assert float(ours.final_alpha_cumprod) == pytest.approx(float(ref.final_alpha_cumprod), rel=2e-6)


@pytest.mark.parametrize("name", [k for k in CONFIGS if CONFIGS[k].get("timestep_spacing", "leading") != "linspace"])
@pytest.mark.parametrize("n", [50, 100])
def test_inverse_timesteps_identical(name, n):
    cfg = CONFIGS[name]
    ref = DDIMInverseScheduler(**cfg)
    ref.set_timesteps(n)
    ours = ddim_inverse_schedule(ScheduleConfig.from_dict(cfg), n)
    np.testing.assert_array_equal(np.asarray(ours.timesteps), ref.timesteps.numpy())


@pytest.mark.parametrize("name", list(CONFIGS))
def test_ddim_step_matches(name, rng):
    cfg = CONFIGS[name]
    n = 50
    ref = DDIMScheduler(**cfg)
    ref.set_timesteps(n)
    sched = ddim_schedule(ScheduleConfig.from_dict(cfg), n)
    x = rng.standard_normal((2, 8, 8, 4)).astype(np.float32)
    eps = rng.standard_normal((2, 8, 8, 4)).astype(np.float32)
    z = rng.standard_normal((2, 8, 8, 4)).astype(np.float32)
    step = jax.jit(lambda i, x, e, eta, z: ddim_step(sched, i, x, e, eta=eta, noise=z))
    for i in (0, 17, n - 1):  # first, middle, last (prev timestep < 0 -> final alpha)
        t = int(ref.timesteps[i])
        for eta in (0.0, 0.7):
            r = ref.step(torch.from_numpy(eps), t, torch.from_numpy(x), eta=eta,
                         variance_noise=torch.from_numpy(z) if eta else None)
            o = step(i, jnp.asarray(x), jnp.asarray(eps), eta, jnp.asarray(z))
            assert _rel(o.prev_sample, r.prev_sample.numpy()) <= 1e-5, (i, eta)
            assert _rel(o.pred_original_sample, r.pred_original_sample.numpy()) <= 1e-5
    # the deterministic path without noise agrees with eta=0 + noise
    o0 = ddim_step(sched, 3, jnp.asarray(x), jnp.asarray(eps))
    o1 = ddim_step(sched, 3, jnp.asarray(x), jnp.asarray(eps), eta=0.0, noise=jnp.asarray(z))
    np.testing.assert_allclose(np.asarray(o0.prev_sample), np.asarray(o1.prev_sample), rtol=0, atol=0)


def test_ddim_thresholding_matches(rng):
    cfg = dict(beta_schedule="linear", thresholding=True, dynamic_thresholding_ratio=0.9, sample_max_value=1.5,
               clip_sample=False)
    ref = DDIMScheduler(**cfg)
    ref.set_timesteps(20)
    sched = ddim_schedule(ScheduleConfig.from_dict(cfg), 20)
    x = 3 * rng.standard_normal((2, 4, 4, 3)).astype(np.float32)
    eps = rng.standard_normal((2, 4, 4, 3)).astype(np.float32)
    # diffusers thresholds over (C, H, W) per batch element: layout does not matter for a quantile
    r = ref.step(torch.from_numpy(eps).permute(0, 3, 1, 2), int(ref.timesteps[5]),
                 torch.from_numpy(x).permute(0, 3, 1, 2))
    o = ddim_step(sched, 5, jnp.asarray(x), jnp.asarray(eps))
    assert _rel(o.prev_sample, r.prev_sample.permute(0, 2, 3, 1).numpy()) <= 1e-5


@pytest.mark.parametrize("name", ["sdxl", "trailing_v", "cosine_sample"])
def test_inverse_step_matches(name, rng):
    cfg = CONFIGS[name]
    n = 50
    ref = DDIMInverseScheduler(**cfg)
    ref.set_timesteps(n)
    sched = ddim_inverse_schedule(ScheduleConfig.from_dict(cfg), n)
    x = rng.standard_normal((1, 8, 8, 4)).astype(np.float32)
    eps = rng.standard_normal((1, 8, 8, 4)).astype(np.float32)
    step = jax.jit(lambda i, x, e: ddim_inverse_step(sched, i, x, e))
    for i in (0, 1, 25, n - 1):  # i = 0: the source index is negative -> initial alpha
        r = ref.step(torch.from_numpy(eps), int(ref.timesteps[i]), torch.from_numpy(x))
        o = step(i, jnp.asarray(x), jnp.asarray(eps))
        assert _rel(o.prev_sample, r.prev_sample.numpy()) <= 1e-5, i


def test_inversion_undoes_sampling_step(rng):
    """With the same eps, an inverse step from t_prev lands back on x_t (DDIM is a deterministic ODE step)."""
    cfg = ScheduleConfig.from_dict(SDXL)
    fwd, inv = ddim_schedule(cfg, 25), ddim_inverse_schedule(cfg, 25)
    x = jnp.asarray(rng.standard_normal((1, 4, 4, 4)).astype(np.float32))
    eps = jnp.asarray(rng.standard_normal((1, 4, 4, 4)).astype(np.float32))
    i = 10  # fwd step i goes t_i -> t_i - 40; the inverse step that lands on t_i is index N-1-i
    x_prev = ddim_step(fwd, i, x, eps).prev_sample
    assert int(inv.timesteps[24 - i]) == int(fwd.timesteps[i])
    back = ddim_inverse_step(inv, 24 - i, x_prev, eps).prev_sample
    np.testing.assert_allclose(np.asarray(back), np.asarray(x), rtol=1e-5, atol=1e-5)


def test_add_noise_matches(rng):
    ref = DDIMScheduler(**SDXL)
    x0 = rng.standard_normal((3, 4, 4, 2)).astype(np.float32)
    z = rng.standard_normal((3, 4, 4, 2)).astype(np.float32)
    t = np.array([0, 499, 999])
    r = ref.add_noise(torch.from_numpy(x0), torch.from_numpy(z), torch.from_numpy(t))
    ours = add_noise(ddim_schedule(ScheduleConfig.from_dict(SDXL), 10).alphas_cumprod, jnp.asarray(x0),
                     jnp.asarray(z), jnp.asarray(t))
    assert _rel(ours, r.numpy()) <= 1e-5


_E = {k: v for k, v in SDXL.items() if k not in ("clip_sample", "set_alpha_to_one")}
EULER = {
    "refiner": dict(_E, interpolation_type="linear", use_karras_sigmas=False),
    "linspace": dict(_E, timestep_spacing="linspace"),
    "trailing_v": dict(_E, timestep_spacing="trailing", prediction_type="v_prediction", final_sigmas_type="sigma_min"),
    "karras": dict(_E, use_karras_sigmas=True),
    "log_linear": dict(_E, interpolation_type="log_linear"),
}


@pytest.mark.parametrize("name", list(EULER))
@pytest.mark.parametrize("n", [50, 100])
def test_euler_schedule_matches(name, n):
    cfg = EULER[name]
    ref = EulerDiscreteScheduler(**cfg)
    ref.set_timesteps(n)
    ours = euler_schedule(ScheduleConfig.from_dict(cfg), n)
    if name == "karras":  # timesteps are derived from float sigmas: equal to float32 rounding
        np.testing.assert_allclose(np.asarray(ours.timesteps), ref.timesteps.numpy(), rtol=1e-5, atol=1e-3)
    else:
        np.testing.assert_array_equal(np.asarray(ours.timesteps), ref.timesteps.numpy())
    np.testing.assert_allclose(np.asarray(ours.sigmas), ref.sigmas.numpy(), rtol=1e-5)
    assert float(ours.init_noise_sigma) == pytest.approx(float(ref.init_noise_sigma), rel=1e-5)


@pytest.mark.parametrize("name", ["refiner", "trailing_v"])
def test_euler_steps_match(name, rng):
    cfg = EULER[name]
    n = 10
    ref = EulerDiscreteScheduler(**cfg)
    ref.set_timesteps(n)
    sched = euler_schedule(ScheduleConfig.from_dict(cfg), n)
    x = rng.standard_normal((1, 8, 8, 4)).astype(np.float32) * float(ref.init_noise_sigma)
    xr, xo = torch.from_numpy(x), jnp.asarray(x)
    step = jax.jit(lambda i, x, e: euler_step(sched, i, x, e))
    for i, t in enumerate(ref.timesteps):
        eps = rng.standard_normal((1, 8, 8, 4)).astype(np.float32)
        inp_r = ref.scale_model_input(xr, t)
        inp_o = euler_scale_model_input(sched, i, xo)
        assert _rel(inp_o, inp_r.numpy()) <= 1e-5
        xr = ref.step(torch.from_numpy(eps), t, xr).prev_sample
        xo = step(i, xo, jnp.asarray(eps)).prev_sample
        assert _rel(xo, xr.numpy()) <= 1e-5, i


def test_euler_churn_and_add_noise(rng):
    cfg = EULER["refiner"]
    ref = EulerDiscreteScheduler(**cfg)
    ref.set_timesteps(10)
    sched = euler_schedule(ScheduleConfig.from_dict(cfg), 10)
    x = rng.standard_normal((1, 4, 4, 4)).astype(np.float32)
    eps = rng.standard_normal((1, 4, 4, 4)).astype(np.float32)
    z = rng.standard_normal((1, 4, 4, 4)).astype(np.float32)
    # diffusers draws churn noise from a generator; give ours the same draw
    g = torch.Generator().manual_seed(0)
    zt = torch.randn((1, 4, 4, 4), generator=torch.Generator().manual_seed(0))
    ref.scale_model_input(torch.from_numpy(x), ref.timesteps[2])
    ref._step_index = 2
    r = ref.step(torch.from_numpy(eps), ref.timesteps[2], torch.from_numpy(x), s_churn=4.0, generator=g)
    o = euler_step(sched, 2, jnp.asarray(x), jnp.asarray(eps), s_churn=4.0, noise=jnp.asarray(zt.numpy()))
    assert _rel(o.prev_sample, r.prev_sample.numpy()) <= 1e-5
    with pytest.raises(InputError, match="noise"):
        euler_step(sched, 2, jnp.asarray(x), jnp.asarray(eps), s_churn=4.0)
    ref2 = EulerDiscreteScheduler(**cfg)
    ref2.set_timesteps(10)
    ref2.set_begin_index(3)
    r = ref2.add_noise(torch.from_numpy(x), torch.from_numpy(z), ref2.timesteps[3:4])
    assert _rel(euler_add_noise(sched, 3, jnp.asarray(x), jnp.asarray(z)), r.numpy()) <= 1e-6


def test_config_file_and_bad_input(tmp_path):
    ref = DDIMScheduler(**SDXL)
    ref.save_config(tmp_path)
    cfg = load_schedule_config(tmp_path)
    assert cfg.steps_offset == 1 and cfg.beta_schedule == "scaled_linear" and not cfg.set_alpha_to_one
    d = json.loads((tmp_path / "scheduler_config.json").read_text())
    d["steps_offset"] = "one"
    with pytest.raises(ConfigError, match="steps_offset"):
        ScheduleConfig.from_dict(d, source="x.json")
    with pytest.raises(ConfigError, match="timestep_spacing"):
        ScheduleConfig.from_dict(dict(SDXL, timestep_spacing="sometimes"))
    with pytest.raises(ConfigError, match="num_inference_steps"):
        ddim_schedule(ScheduleConfig.from_dict(SDXL), 1001)
    with pytest.raises(ConfigError, match="linspace"):
        ddim_inverse_schedule(ScheduleConfig.from_dict(dict(SDXL, timestep_spacing="linspace")), 10)
    with pytest.raises(InputError, match="noise"):
        sched = ddim_schedule(ScheduleConfig.from_dict(SDXL), 10)
        ddim_step(sched, 0, jnp.zeros((1, 2, 2, 1)), jnp.zeros((1, 2, 2, 1)), eta=0.5)
    with pytest.raises(InputError, match="shape"):
        ddim_step(sched, 0, jnp.zeros((1, 2, 2, 1)), jnp.zeros((1, 2, 2, 2)))
