"""Sampling loops (lax.scan) with analytic noise predictors, against diffusers' scheduler loops."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch
from diffusers import DDIMInverseScheduler, DDIMScheduler, EulerDiscreteScheduler
from diffusers.pipelines.stable_diffusion_xl.pipeline_stable_diffusion_xl import rescale_noise_cfg as ref_rescale

from sculptjax.diffusion import (ScheduleConfig, ddim_invert, ddim_inverse_schedule, ddim_sample, ddim_schedule,
                                 euler_sample, euler_schedule, guided_eps)
from sculptjax.errors import InputError

SDXL = dict(beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear", clip_sample=False,
            set_alpha_to_one=False, steps_offset=1, timestep_spacing="leading")
SHAPE = (2, 4, 4, 3)
RNG = np.random.default_rng(0)
W = RNG.standard_normal((3, 3)).astype(np.float32) * 0.5


def eps_np(x, t, cond):
    """An analytic, nonlinear, timestep- and condition-dependent 'noise predictor' (numpy, NHWC)."""
    return np.tanh(x @ W + np.float32(t) / 1000.0) + cond[:, None, None, :]


def eps_jax(x, t, cond):
    return jnp.tanh(x @ jnp.asarray(W) + jnp.asarray(t, jnp.float32) / 1000.0) + cond["c"][:, None, None, :]


def _cfg_np(x, t, c, u, g, rescale=0.0):
    e_u, e_c = eps_np(x, t, u), eps_np(x, t, c)
    e = e_u + g * (e_c - e_u)
    if rescale:
        e = ref_rescale(torch.from_numpy(e), torch.from_numpy(e_c), rescale).numpy()
    return e


def _rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.fixture
def data(rng):
    x = rng.standard_normal(SHAPE).astype(np.float32)
    c = rng.standard_normal((2, 3)).astype(np.float32) * 0.3
    u = rng.standard_normal((2, 3)).astype(np.float32) * 0.3
    return x, c, u


@pytest.mark.parametrize("eta,rescale,start", [(0.0, 0.0, 0), (0.0, 0.7, 3), (0.5, 0.0, 0)])
def test_ddim_sample_matches_diffusers_loop(data, eta, rescale, start):
    x, c, u = data
    n, g = 12, 6.0
    ref = DDIMScheduler(**SDXL)
    ref.set_timesteps(n)
    key = jax.random.PRNGKey(7)
    noises = [np.asarray(jax.random.normal(k, SHAPE)) for k in jax.random.split(key, n - start)] if eta else None
    xr = torch.from_numpy(x)
    for j, t in enumerate(ref.timesteps[start:]):
        e = _cfg_np(xr.numpy(), int(t), c, u, g, rescale)
        xr = ref.step(torch.from_numpy(e), t, xr, eta=eta,
                      variance_noise=torch.from_numpy(noises[j]) if eta else None).prev_sample
    sched = ddim_schedule(ScheduleConfig.from_dict(SDXL), n)
    res = ddim_sample(eps_jax, sched, jnp.asarray(x), {"c": jnp.asarray(c)}, {"c": jnp.asarray(u)},
                      guidance_scale=g, guidance_rescale=rescale, eta=eta, key=key if eta else None,
                      start_index=start, return_trajectory=True)
    assert _rel(res.sample, xr.numpy()) <= 1e-5
    assert res.trajectory.shape == (n - start,) + SHAPE
    np.testing.assert_array_equal(np.asarray(res.trajectory[-1]), np.asarray(res.sample))


def test_ddim_invert_matches_diffusers_loop(data):
    x, c, _ = data
    n = 15
    ref = DDIMInverseScheduler(**SDXL)
    ref.set_timesteps(n)
    xr = torch.from_numpy(x)
    for t in ref.timesteps:
        xr = ref.step(torch.from_numpy(eps_np(xr.numpy(), int(t), c)), t, xr).prev_sample
    sched = ddim_inverse_schedule(ScheduleConfig.from_dict(SDXL), n)
    res = ddim_invert(eps_jax, sched, jnp.asarray(x), {"c": jnp.asarray(c)})
    assert _rel(res.sample, xr.numpy()) <= 1e-5
    assert res.trajectory.shape == (n,) + SHAPE
    part = ddim_invert(eps_jax, sched, jnp.asarray(x), {"c": jnp.asarray(c)}, num_steps=5)
    # A 5-step scan is another compiled program than the 15-step one: float32 steps may round
    # differently (fusion, reduction order), a few ulps per step of unit-scale latents.
    np.testing.assert_allclose(np.asarray(part.sample), np.asarray(res.trajectory[4]), rtol=1e-5, atol=1e-5)


def test_euler_sample_matches_diffusers_loop(data):
    x, c, u = data
    n, g = 8, 5.0
    ref = EulerDiscreteScheduler(**{k: v for k, v in SDXL.items() if k not in ("clip_sample", "set_alpha_to_one")})
    ref.set_timesteps(n)
    x0 = x * float(ref.init_noise_sigma)
    xr = torch.from_numpy(x0)
    for t in ref.timesteps:
        inp = ref.scale_model_input(xr, t)
        e = _cfg_np(inp.numpy(), float(t), c, u, g)
        xr = ref.step(torch.from_numpy(e), t, xr).prev_sample
    sched = euler_schedule(ScheduleConfig.from_dict(SDXL), n)
    res = euler_sample(eps_jax, sched, jnp.asarray(x) * sched.init_noise_sigma, {"c": jnp.asarray(c)},
                       {"c": jnp.asarray(u)}, guidance_scale=g)
    assert _rel(res.sample, xr.numpy()) <= 1e-5


def _oracle(x0, ac):
    """The exact eps of x_t for a known clean x0: x0_hat == x0 at every step."""
    def eps(x, t, cond):
        a = ac[t]
        return (x - jnp.sqrt(a) * x0) / jnp.sqrt(1 - a)
    return eps


def test_oracle_denoiser_recovers_x0_and_inversion_round_trip(data):
    x, _, _ = data
    cfg = ScheduleConfig.from_dict(dict(SDXL, set_alpha_to_one=True))
    fwd, inv = ddim_schedule(cfg, 20), ddim_inverse_schedule(cfg, 20)
    x0 = jnp.asarray(x)
    eps = _oracle(x0, fwd.alphas_cumprod)
    noise = jnp.asarray(np.random.default_rng(5).standard_normal(SHAPE).astype(np.float32))
    a = fwd.alphas_cumprod[fwd.timesteps[0]]
    x_T = jnp.sqrt(a) * x0 + jnp.sqrt(1 - a) * noise
    cond = {"c": jnp.zeros((2, 3))}
    out = ddim_sample(eps, fwd, x_T, cond, None).sample
    np.testing.assert_allclose(np.asarray(out), x, rtol=1e-4, atol=1e-4)
    # inverting x0 with the same oracle reaches sqrt(abar_T) x0 + sqrt(1 - abar_T) eps-consistent latent,
    # and sampling it back gives x0 again
    z = ddim_invert(eps, inv, x0, cond).sample
    back = ddim_sample(eps, fwd, z, cond, None).sample
    np.testing.assert_allclose(np.asarray(back), x, rtol=1e-4, atol=1e-4)


def test_guidance_properties(data):
    x, c, u = data
    sched = ddim_schedule(ScheduleConfig.from_dict(SDXL), 6)
    C, U = {"c": jnp.asarray(c)}, {"c": jnp.asarray(u)}
    # g = 1 is the conditional prediction alone
    e1 = guided_eps(eps_jax, jnp.asarray(x), 500, C, U, 1.0)
    np.testing.assert_allclose(np.asarray(e1), np.asarray(eps_jax(jnp.asarray(x), 500, C)), rtol=1e-5, atol=1e-6)
    # a vmapped sweep over traced guidance scales equals separate runs
    run = lambda g: ddim_sample(eps_jax, sched, jnp.asarray(x), C, U, guidance_scale=g).sample  # noqa: E731
    gs = jnp.asarray([1.5, 4.0, 7.5])
    swept = jax.jit(jax.vmap(run))(gs)
    for k, g in enumerate([1.5, 4.0, 7.5]):
        np.testing.assert_allclose(np.asarray(swept[k]), np.asarray(run(g)), rtol=1e-5, atol=1e-6)
    assert not np.allclose(np.asarray(swept[0]), np.asarray(swept[2]))


def test_gradients_through_the_loop(data):
    x, c, u = data
    sched = ddim_schedule(ScheduleConfig.from_dict(SDXL), 4)
    C, U = {"c": jnp.asarray(c)}, {"c": jnp.asarray(u)}
    f = lambda xT, g: jnp.sum(ddim_sample(eps_jax, sched, xT, C, U, guidance_scale=g).sample ** 2)  # noqa: E731
    gx, gg = jax.grad(f, argnums=(0, 1))(jnp.asarray(x), 3.0)
    d = jnp.asarray(np.random.default_rng(1).standard_normal(SHAPE).astype(np.float32))
    h = 1e-2
    fd = (f(jnp.asarray(x) + h * d, 3.0) - f(jnp.asarray(x) - h * d, 3.0)) / (2 * h)
    assert float(jnp.sum(gx * d)) == pytest.approx(float(fd), rel=2e-2)
    fdg = (f(jnp.asarray(x), 3.0 + h) - f(jnp.asarray(x), 3.0 - h)) / (2 * h)
    assert float(gg) == pytest.approx(float(fdg), rel=2e-2)


def test_bad_inputs(data):
    x, c, u = data
    sched = ddim_schedule(ScheduleConfig.from_dict(SDXL), 6)
    with pytest.raises(InputError, match="key"):
        ddim_sample(eps_jax, sched, jnp.asarray(x), {"c": jnp.asarray(c)}, eta=0.3)
    with pytest.raises(InputError, match="batch"):
        ddim_sample(eps_jax, sched, jnp.asarray(x), {"c": jnp.asarray(c[:1])})
    with pytest.raises(InputError, match="start_index"):
        ddim_sample(eps_jax, sched, jnp.asarray(x), {"c": jnp.asarray(c)}, start_index=6)
