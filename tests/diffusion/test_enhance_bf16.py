"""A whole tiny enhancement in bf16 against the same one in fp32.

The models are the tiny SDXL set (micro UNet, its depth ControlNet, the VAE, the micro refiner),
the run is CFG's: depth-ControlNet DDIM inversion, PnP sampling with injection, blend-in and the
refiner handoff, 10 steps. The bf16 models are the fp32 ones with their parameters rounded to
bf16 and ``dtype=bfloat16`` (what the loaders give for ``precision='bf16'``).

The bound on the decoded image (relative L2 against the fp32 image): the float32 parts of the
policy (latents, scheduler arithmetic, CFG, blend-in) add no error of their own, so the error is
the bf16 error of the network evaluations, carried to the end. One evaluation of the controlled
UNet in bf16 differs from fp32 by ``e_net`` (measured here on the first inversion step's input)
and the decoder by ``e_vae`` (measured on the fp32 run's final latent). Each of the n sequential
evaluations (inversion steps + base steps + refiner steps) adds at most its ``e_net`` to the
latent's relative error when the step maps are non-expansive, so the image error is at most
``e_vae + n * e_net`` (errors adding linearly, the worst case; independent roundings would add
as ``sqrt(n)``). The test also checks the float32 island holds: the bf16 run's latents are
float32 and its image is not the fp32 image (the networks really ran in bf16).
"""

import dataclasses
import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tiny_sdxl as TS
from sculptjax.diffusion.enhance import EnhanceConfig, sdxl_control_fn, sdxl_unet_fn
from sculptjax.diffusion.pnp import controlled_eps_fn
from sculptjax.precision import cast_floating

pytestmark = pytest.mark.slow  # collected first (tests/conftest.py)

H = W = 64
CFG = EnhanceConfig(class_name="dog", num_inference_steps=10, mask_dilation=9, azimuth=170.0)


def _in(component, dtype):
    from sculptjax.models.pipeline import Component

    return Component(component.module.clone(dtype=dtype), cast_floating(component.params, dtype))


@functools.lru_cache(maxsize=None)
def _models(dtype):
    """(base, refiner, controlnet) in ``dtype``; the weights are the float32 tiny set's, rounded."""
    from sculptjax.models.pipeline import Component, Pipeline

    unet = Component(*TS.tiny_unet(micro=True)[2])
    vae = Component(*TS.tiny_vae())
    sched = dict(TS.SCHEDULER_CONFIG, _class_name="DDIMScheduler")
    base = Pipeline(_in(unet, dtype), _in(vae, dtype), None, None, None, None, None, sched, {}, Path("tiny"))
    euler = dict(TS.SCHEDULER_CONFIG, _class_name="EulerDiscreteScheduler")
    refiner = Pipeline(_in(Component(*TS.tiny_refiner_unet()), dtype), None, None, None, None, None, None, euler, {},
                       Path("tiny-refiner"))
    return base, refiner, _in(Component(*TS.tiny_micro_controlnet()), dtype)


def _inputs():
    r = np.random.default_rng(0)
    photo, coarse = r.random((H, W, 3)).astype(np.float32), r.random((H, W, 3)).astype(np.float32)
    mask = np.zeros((H, W), np.float32)
    mask[24:40, 20:44] = 1.0
    return dict(photo=photo, coarse=coarse, control_depth=r.random((H, W)).astype(np.float32), mask=mask,
                encode=TS.fake_encoder(0), refiner_encode=TS.fake_encoder(1))


def _enhance(dtype):
    from sculptjax.pipeline.enhance_images import enhance_photo

    base, refiner, controlnet = _models(dtype)
    return enhance_photo(base, cfg=CFG, controlnet=controlnet, refiner=refiner, **_inputs()).image


@functools.partial(jax.jit, static_argnums=(0, 1, 2, 3))
def _controlled_eps(unet_module, control_module, vae_module, dtype_name, up, cp, vp, x, cond, image):
    """One inversion-step evaluation (the ControlNet and the UNet) on the coarse render's latent."""
    from sculptjax.models.pipeline import Component
    from sculptjax.models.vae import encode_diffusion_latent

    z = encode_diffusion_latent(vae_module, vp, x[None] * 2.0 - 1.0)
    eps_fn = controlled_eps_fn(sdxl_unet_fn(Component(unet_module, up)), sdxl_control_fn(Component(control_module, cp)),
                               image, CFG.controlnet_scale)
    return eps_fn(z, 761, cond)


def _step_eps(dtype):
    base, _, cn = _models(dtype)
    a = _inputs()
    cond = {"encoder_hidden_states": jnp.asarray(np.random.default_rng(3).standard_normal((1, TS.L, TS.D)), jnp.float32),
            "text_embeds": jnp.ones((1, TS.P), jnp.float32), "time_ids": jnp.full((1, 6), 64.0, jnp.float32)}
    image = jnp.asarray(np.repeat(a["control_depth"][..., None], 3, -1))[None]
    return _controlled_eps(base.unet.module, cn.module, base.vae.module, jnp.dtype(dtype).name, base.unet.params,
                           cn.params, base.vae.params, jnp.asarray(a["coarse"]), cond, image)


def _rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@functools.partial(jax.jit, static_argnums=0)
def _decode(vae_module, vp, z):
    from sculptjax.models.vae import decode_diffusion_latent

    return decode_diffusion_latent(vae_module, vp, z)


def _vae_error():
    """The bf16 decoder's error on a latent of the run's size (the fp32 encoding of the coarse render)."""
    from sculptjax.models.vae import encode_diffusion_latent

    b32, b16 = _models(jnp.float32)[0], _models(jnp.bfloat16)[0]
    z = encode_diffusion_latent(b32.vae.module, b32.vae.params, jnp.asarray(_inputs()["coarse"])[None] * 2.0 - 1.0)
    return _rel(_decode(b16.vae.module, b16.vae.params, z), _decode(b32.vae.module, b32.vae.params, z))


def test_bf16_enhancement_within_the_accumulated_step_error():
    from sculptjax.diffusion.refiner import base_steps, handoff_cutoff
    from sculptjax.diffusion.schedules import ScheduleConfig, discrete_timesteps

    img32, img16 = _enhance(jnp.float32), _enhance(jnp.bfloat16)
    eps16 = _step_eps(jnp.bfloat16)
    assert eps16.dtype == jnp.float32  # eps leaves the bf16 UNet for the float32 sampler
    e_net, e_vae = _rel(eps16, _step_eps(jnp.float32)), _vae_error()
    sc = ScheduleConfig.from_dict(dict(TS.SCHEDULER_CONFIG))
    N = CFG.num_inference_steps
    n_base = base_steps(discrete_timesteps(sc, N), handoff_cutoff(sc.num_train_timesteps, CFG.high_noise_frac))
    n_evals = N + n_base + (N - n_base)  # inversion, PnP base steps, refiner steps
    err = _rel(img16, img32)
    print(f"bf16 enhancement: image error {err:.3e}, e_net {e_net:.3e}, e_vae {e_vae:.3e}, {n_evals} evaluations")
    assert 1e-4 < e_net < 5e-2 and 1e-4 < e_vae < 5e-2  # the bf16 networks ran in bf16
    assert err > 1e-4  # the bf16 run is not the fp32 run
    bound = e_vae + n_evals * e_net
    assert err <= bound, f"bf16 image error {err:.3e} > bound {bound:.3e} (e_net {e_net:.3e}, {n_evals} evaluations)"
