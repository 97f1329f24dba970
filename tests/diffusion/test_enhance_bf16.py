"""A whole tiny enhancement in bf16 against the same one in fp32.

The models are the tiny SDXL set (micro UNet, its depth ControlNet, the VAE, the micro refiner),
the run is CFG's: depth-ControlNet DDIM inversion, PnP sampling with injection, blend-in and the
refiner handoff, 10 steps. The bf16 models are the fp32 ones with their parameters rounded to
bf16 and ``dtype=bfloat16`` (what the loaders give for ``precision='bf16'``).

The bound on the decoded image, relative L2 against the fp32 image. A bf16 run is the fp32 run
with two kinds of relative perturbations of at most bf16's unit roundoff u = 2^-8: every weight
rounded, and every network op's output rounded (the float32 parts of the policy, the latents,
scheduler, CFG and blend-in, add none). How far such perturbations move the decoded image depends
on the trajectory (the inversion, the CFG amplification, the refiner), so the test measures it:
the spread S is the largest relative L2 distance to the fp32 image of fp32 runs whose weights are
multiplied by 1 + d, d uniform in [-u, u] (two draws). To first order the image error is linear
in the perturbations, and the activations' roundings are perturbations of the same relative size
at the outputs of the same layers, so the bf16 error is at most the weights' share plus the
activations' share: ``err <= 2 S``. Too loose a network (a bf16 op that loses more than bf16's
digits, a float32 island left in bf16) breaks it; so would a trajectory that amplifies errors
differently from weight noise, which is what the factor 2 leaves room for. The fp32 program is
compiled once: the perturbed runs are its parameters.
"""

import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tiny_sdxl as TS
from sculptjax.diffusion.enhance import EnhanceConfig

pytestmark = pytest.mark.heavy  # collected first (tests/conftest.py)

H = W = 64
CFG = EnhanceConfig(class_name="dog", num_inference_steps=10, mask_dilation=9, azimuth=170.0)


def _in(component, dtype):
    """The component computing in ``dtype``, its floating parameters rounded to it on the host: cast
    by JAX, every distinct leaf shape would compile a conversion program of its own."""
    from sculptjax.models.pipeline import Component

    def leaf(a):
        a = np.asarray(a)
        return jax.device_put(a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a)

    return Component(component.module.clone(dtype=dtype), jax.tree_util.tree_map(leaf, component.params))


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


def _rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def _perturbed(models, seed, u):
    """The models with every floating parameter multiplied by 1 + d, d ~ U[-u, u] (float32). Drawn
    on the host: drawn by JAX, every distinct leaf shape compiles programs of its own (in one jitted
    program, a kernel per leaf), more compile time than the perturbed runs themselves take."""
    from sculptjax.models.pipeline import Component

    rng = np.random.default_rng(seed)

    def jitter(c):
        def leaf(a):
            a = np.asarray(a)
            return jax.device_put(a * (1.0 + rng.uniform(-u, u, a.shape)).astype(a.dtype))

        return Component(c.module, jax.tree_util.tree_map(leaf, c.params))

    base, refiner, cn = models
    base = base._replace(unet=jitter(base.unet), vae=jitter(base.vae))
    return base, refiner._replace(unet=jitter(refiner.unet)), jitter(cn)


def test_bf16_enhancement_within_twice_the_bf16_weight_noise_spread():
    from sculptjax.pipeline.enhance_fn import make_enhance_fn
    from sculptjax.pipeline.enhance_images import enhance_photo

    m32 = _models(jnp.float32)
    fn = make_enhance_fn(m32[0], CFG, controlnet=m32[2], refiner=m32[1])

    def run(models, enhance_fn=None):
        base, refiner, cn = models
        return enhance_photo(base, cfg=CFG, controlnet=cn, refiner=refiner, enhance_fn=enhance_fn, **_inputs()).image

    img32 = run(m32, fn)
    u = 2.0 ** -8  # bf16's unit roundoff: 8 significant bits
    spread = max(_rel(run(_perturbed(m32, seed, u), fn), img32) for seed in (1, 2))
    img16 = run(_models(jnp.bfloat16))
    err = _rel(img16, img32)
    assert img16.dtype == np.float32 and np.isfinite(img16).all()
    assert 1e-4 < spread < 0.5  # the weight noise moves the image, and not beyond recognition
    assert err > 1e-4  # the bf16 run is not the fp32 run
    assert err <= 2 * spread, f"bf16 image error {err:.3e} > 2 x spread {spread:.3e}"
