"""One-shot LoRA DreamBooth on a tiny SDXL-like UNet: the loss drops, the saved LoRA reloads
exactly, diffusers reads the file to the same outputs, remat/bf16/prior preservation run."""

import copy

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

import tiny_sdxl as TS
from sculptjax.diffusion.dreambooth import (DreamBoothConfig, denoising_loss, load_dreambooth_lora,
                                            save_dreambooth_lora, train_dreambooth)
from sculptjax.diffusion.schedules import ScheduleConfig, alphas_cumprod_from_config
from sculptjax.errors import ConfigError, InputError
from sculptjax.models.lora import merge_lora
from tests.models.fast_compile import XLA_PIPELINES

pytestmark = pytest.mark.heavy  # collected first (tests/conftest.py)

# Each training test runs its programs under XLA:CPU's cheap optimisation pipeline in `make test`
# and under the default pipeline in `make test-slow`: the properties (the loss falls, exact reload,
# diffusers parity, bf16 against float32 on the same draws) compare programs compiled alike, and
# the default pipeline adds compile time, which dominates these tests (XLA_PIPELINES).


def _jit(fn, compiler_options):
    return jax.jit(fn, compiler_options=compiler_options)


def _cond(rng):
    c = TS.random_cond(rng, 1)
    return {"encoder_hidden_states": jnp.asarray(c["text"]), "text_embeds": jnp.asarray(c["text_embeds"]),
            "time_ids": jnp.asarray(c["time_ids"])}, c


def _jit_train(module, cfg, compiler_options):
    """train_dreambooth as one jitted program; parameters and data are its arguments, not constants
    folded into the program (and the eager setup around the training scan is compiled with it)."""
    def train(params, z, cond, ac, key, class_latents=None, class_cond=None):
        return train_dreambooth(module, params, z, cond, ac, cfg, key, class_latents=class_latents,
                                class_cond=class_cond)
    return _jit(train, compiler_options)


def _eval_loss_fn(module, params, z, cond, ac, compiler_options, n=8):
    """lora -> the mean denoising loss over n fixed (noise, timestep) draws: one jitted program
    taking the adapters as an argument, so the losses before and after training share it."""
    ks = jax.random.split(jax.random.PRNGKey(123), n)
    ts = jnp.linspace(50, 950, n).astype(jnp.int32)

    def one(lr, k, t):
        return denoising_loss(module, params, lr, z[None], cond, t[None], jax.random.normal(k, (1,) + z.shape), ac)

    return _jit(lambda lr: jnp.mean(jax.vmap(one, in_axes=(None, 0, 0))(lr, ks, ts)), compiler_options)


@pytest.mark.parametrize("xla", XLA_PIPELINES)
def test_lora_training_reduces_loss_and_reloads_exactly(rng, tmp_path, xla):
    m, _, (module, params) = TS.tiny_unet(micro=True)
    ac = jnp.asarray(alphas_cumprod_from_config(ScheduleConfig(**TS.SCHEDULER_CONFIG)))
    z = jnp.asarray(0.8 * rng.standard_normal((8, 8, 4)).astype(np.float32))
    cond, cond_np = _cond(rng)
    # attention projections (diffusers' DreamBooth targets) plus conv_in / conv_out: a random tiny UNet
    # needs the extra capacity to fit one image in a few steps
    cfg = DreamBoothConfig(steps=20, learning_rate=1e-2, rank=4, grad_accumulation=1,
                           targets=("to_q", "to_k", "to_v", "to_out_0", "conv_in", "conv_out"))
    res = _jit_train(module, cfg, xla)(params, z, cond, ac, jax.random.PRNGKey(0))
    assert res.losses.shape == (20,) and np.isfinite(np.asarray(res.losses)).all()
    zero = res.lora.replace(weights={p: {"down": w["down"], "up": jnp.zeros_like(w["up"])}
                                     for p, w in res.lora.weights.items()})
    eval_loss = _eval_loss_fn(module, params, z, cond, ac, xla)
    before, after = float(eval_loss(zero)), float(eval_loss(res.lora))
    assert after < 0.9 * before, (before, after)

    save_dreambooth_lora(tmp_path / "pytorch_lora_weights.safetensors", res.lora)
    back = load_dreambooth_lora(tmp_path, params)
    x = jnp.asarray(rng.standard_normal((1, 8, 8, 4)).astype(np.float32))
    run = _jit(lambda p: module.apply({"params": p}, x, jnp.int32(400), cond["encoder_hidden_states"],
                                      added_cond={"text_embeds": cond["text_embeds"], "time_ids": cond["time_ids"]}),
               xla)
    # the trained adapters through the host, like the reloaded ones: their arrays carry the training
    # mesh in their type, and ``run`` would compile a second program for merged trees of that type
    ours = np.asarray(run(merge_lora(params, jax.device_get(res.lora))))
    np.testing.assert_array_equal(np.asarray(run(merge_lora(params, back))), ours)

    # the file is diffusers' format: a torch UNet loads it and predicts the same noise
    # on a copy: peft's wrappers stay in a module after delete_adapters, and ``m`` is cached for other tests
    m = copy.deepcopy(m)
    m.load_lora_adapter(str(tmp_path / "pytorch_lora_weights.safetensors"), prefix="unet", adapter_name="sks")
    with torch.no_grad():
        ref = TS.torch_unet_call(m, np.asarray(x).transpose(0, 3, 1, 2).copy(), 400, cond_np).numpy()
    ref = ref.transpose(0, 2, 3, 1)
    assert np.abs(ours - ref).max() / np.abs(ref).max() < 1e-4
    base = np.asarray(run(params))
    assert np.abs(ours - base).max() > 1e-3  # the adapters changed the model


@pytest.mark.parametrize("xla", XLA_PIPELINES)
def test_remat_bf16_and_prior_preservation(rng, xla):
    _, _, (module, params) = TS.tiny_unet(micro=True)
    ac = jnp.asarray(alphas_cumprod_from_config(ScheduleConfig(**TS.SCHEDULER_CONFIG)))
    z = jnp.asarray(rng.standard_normal((8, 8, 4)).astype(np.float32))
    cond, _ = _cond(rng)
    cls = jnp.asarray(rng.standard_normal((3, 8, 8, 4)).astype(np.float32))
    ccond, _ = _cond(rng)
    key = jax.random.PRNGKey(4)
    args = (params, z, cond, ac, key, cls, ccond)
    f32 = _jit_train(module, DreamBoothConfig(steps=1, grad_accumulation=2), xla)(*args)
    low = _jit_train(module, DreamBoothConfig(steps=1, grad_accumulation=2, remat=True, precision="bf16"), xla)(*args)
    l32, l16 = np.asarray(f32.losses), np.asarray(low.losses)
    assert np.isfinite(l16).all()
    np.testing.assert_allclose(l16[0], l32[0], rtol=5e-2)  # same draws, bf16 compute
    assert jax.tree_util.tree_leaves(low.lora.weights)[0].dtype == jnp.float32  # master weights stay f32
    # fp16 with static loss scaling: the same loss, and AdamW's first step (the sign of each gradient
    # entry, 0 where it flushed to zero) agrees with fp32's
    half = _jit_train(module, DreamBoothConfig(steps=1, grad_accumulation=2, precision="fp16"), xla)(*args)
    np.testing.assert_allclose(np.asarray(half.losses)[0], l32[0], rtol=2e-2)
    up32 = np.concatenate([np.asarray(w["up"]).ravel() for w in f32.lora.weights.values()])
    up16 = np.concatenate([np.asarray(w["up"]).ravel() for w in half.lora.weights.values()])
    assert np.isfinite(up16).all() and np.mean(np.sign(up16) == np.sign(up32)) >= 0.9
    # accumulation: one optimizer step over 2 micro-steps; the adapters moved
    moved = [np.abs(np.asarray(w["up"])).max() for w in low.lora.weights.values()]
    assert max(moved) > 0


def test_dreambooth_errors():
    with pytest.raises(ConfigError):
        DreamBoothConfig(precision="float16")
    with pytest.raises(ConfigError):
        DreamBoothConfig(steps=0)
    _, _, (module, params) = TS.tiny_unet(micro=True)
    with pytest.raises(InputError, match="both"):
        train_dreambooth(module, params, jnp.zeros((8, 8, 4)), {}, jnp.ones((10,)), DreamBoothConfig(steps=1),
                         jax.random.PRNGKey(0), class_latents=jnp.zeros((1, 8, 8, 4)))
    # the class prompt's conditioning and images must have the instance's shapes (one scanned pass)
    cond, _ = _cond(np.random.default_rng(0))
    longer = dict(cond, encoder_hidden_states=jnp.zeros((1, 7, cond["encoder_hidden_states"].shape[-1])))
    for latents, ccond, want in ((jnp.zeros((1, 8, 8, 4)), longer, "keys and shapes of instance_cond"),
                                 (jnp.zeros((1, 4, 4, 4)), cond, r"\(K,\) \+ the instance")):
        with pytest.raises(InputError, match=want):
            train_dreambooth(module, params, jnp.zeros((8, 8, 4)), cond, jnp.ones((10,)), DreamBoothConfig(steps=1),
                             jax.random.PRNGKey(0), class_latents=latents, class_cond=ccond)
