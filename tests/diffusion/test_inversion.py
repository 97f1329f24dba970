"""Depth-controlled DDIM inversion: parity with diffusers' DDIMInverseScheduler loop on a tiny
SDXL-like UNet, and inversion + sampling reconstruction error against diffusers' own."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

import pnp_standin as S
import tiny_sdxl as TS
from sculptjax.diffusion.ddim import ddim_inverse_schedule, ddim_schedule
from sculptjax.diffusion.inversion import invert_latent
from sculptjax.diffusion.pnp import controlled_eps_fn
from sculptjax.diffusion.sampling import ddim_sample
from sculptjax.diffusion.schedules import ScheduleConfig
from sculptjax.errors import InputError
from tests.models.fast_compile import jit as cheap_jit

pytestmark = pytest.mark.heavy  # collected first (tests/conftest.py)


def _diffusers_invert_and_reconstruct(m, z0, cond, n):
    from diffusers import DDIMInverseScheduler, DDIMScheduler

    inv = DDIMInverseScheduler(**TS.SCHEDULER_CONFIG)
    inv.set_timesteps(n)
    fwd = DDIMScheduler(**TS.SCHEDULER_CONFIG)
    fwd.set_timesteps(n)
    x = torch.from_numpy(z0.transpose(2, 0, 1)[None].copy())
    traj = []
    with torch.no_grad():
        for t in inv.timesteps:
            x = inv.step(TS.torch_unet_call(m, x.numpy(), t, cond), t, x).prev_sample
            traj.append(x[0].numpy().transpose(1, 2, 0))
        for t in fwd.timesteps:
            x = fwd.step(TS.torch_unet_call(m, x.numpy(), t, cond), t, x).prev_sample
    return np.stack(traj), x[0].numpy().transpose(1, 2, 0)


def test_inversion_matches_diffusers_and_reconstructs_as_well(rng):
    # the micro UNet: parity of the inversion loop needs a real conditioned UNet, not a deep one
    m, _, (module, params) = TS.tiny_unet(micro=True)
    n = 20
    cfg = ScheduleConfig(**TS.SCHEDULER_CONFIG)
    z0 = (0.5 * rng.standard_normal((8, 8, 4))).astype(np.float32)
    cond = TS.random_cond(rng, 1)
    # the UNet parameters are arguments of the two programs, not constants folded into them; a
    # parity check, so both compile under XLA:CPU's cheap pipeline (tests/models/fast_compile.py)
    inv = cheap_jit(lambda p, z, c: invert_latent(TS.make_unet_fn(module, p), ddim_inverse_schedule(cfg, n), z, c))(
        params, jnp.asarray(z0), TS.to_jax_cond(cond))

    def reconstruct(p, x, c):
        eps_fn = controlled_eps_fn(TS.make_unet_fn(module, p), None, None, 0.0)
        return ddim_sample(lambda a, t, cc: eps_fn(a, t, cc), ddim_schedule(cfg, n), x, c, None).sample

    rec = cheap_jit(reconstruct)(params, inv[-1][None], TS.to_jax_cond(cond))[0]
    ref_traj, ref_rec = _diffusers_invert_and_reconstruct(m, z0, cond, n)
    assert inv.shape == (n, 8, 8, 4)
    rel = np.abs(np.asarray(inv) - ref_traj).max() / np.abs(ref_traj).max()
    assert rel < 1e-4, rel
    err_ours = np.abs(np.asarray(rec) - z0).mean()
    err_ref = np.abs(ref_rec - z0).mean()
    assert err_ours <= 1.01 * err_ref + 1e-5, (err_ours, err_ref)
    # same round trip, not merely as good: the reconstructions agree with each other
    assert np.abs(np.asarray(rec) - ref_rec).max() / np.abs(ref_rec).max() < 1e-3
    print(f"reconstruction mean |err|: ours {err_ours:.6g}, diffusers {err_ref:.6g}; inverted latents rel {rel:.2e}")


def test_depth_control_enters_inversion(key):
    """With a ControlNet function the inverted path depends on the control image and scale; scale 0
    equals no control; the stand-in gives exact algebra without a network."""
    p = S.init(key)
    cfg = S.SDXL_SCHEDULE
    sch = ddim_inverse_schedule(cfg, 8)
    z0 = jax.random.normal(jax.random.PRNGKey(1), (4, 4, S.C))
    c = S.text(jax.random.PRNGKey(2))
    img = jax.random.uniform(jax.random.PRNGKey(3), (1, 4, 4, 3))
    f = jax.jit(lambda im, s: invert_latent(S.make_unet_fn(p), sch, z0, c, control_fn=S.make_control_fn(p),
                                            control_image=im, control_scale=s))
    none = invert_latent(S.make_unet_fn(p), sch, z0, c)
    # scale 0 adds exact zeros, but the jitted program and the plain call are compiled apart:
    # float32 agreement of unit-scale latents over 8 steps, not bit equality.
    np.testing.assert_allclose(np.asarray(f(img, 0.0)), np.asarray(none), rtol=1e-5, atol=1e-5)
    a, b = np.asarray(f(img, 0.5)), np.asarray(f(1.0 - img, 0.5))
    assert np.abs(a - np.asarray(none)).max() > 1e-3 and np.abs(a - b).max() > 1e-3
    with pytest.raises(InputError, match="one \\(h, w, C\\)"):
        invert_latent(S.make_unet_fn(p), sch, z0[None], c)
    with pytest.raises(InputError, match="control_image"):
        invert_latent(S.make_unet_fn(p), sch, z0, c, control_fn=S.make_control_fn(p))
