"""Runs on several host devices (``XLA_FLAGS=--xla_force_host_platform_device_count=4`` set by the
caller before JAX starts) and prints one JSON line of measurements for ``tests/test_sharding.py``:
each sharded stage against the same stage on one device, and the shardings of the compiled grid.

    XLA_FLAGS=--xla_force_host_platform_device_count=4 python tests/multi_device_checks.py
"""

import dataclasses
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_numpy_dtype_promotion", "strict")
sys.path.insert(0, str(Path(__file__).parent / "diffusion"))
sys.path.insert(0, str(Path(__file__).parent / "nerf"))


def _max_rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))


def _tiny_base():
    import tiny_sdxl as TS
    from sculptjax.models.pipeline import Component, Pipeline

    _, _, (um, up) = TS.tiny_unet(micro=True)
    vm, vp = TS.tiny_vae()
    sched = dict(TS.SCHEDULER_CONFIG, _class_name="DDIMScheduler")
    return Pipeline(Component(um, up), Component(vm, vp), None, None, None, None, None, sched, {}, Path("tiny"))


def enhancement_grid(out):
    """A grid of 6 knob settings on 4 devices (padded to 8) against 1 device; the shardings."""
    import tiny_sdxl as TS
    from sculptjax.diffusion.enhance import EnhanceConfig
    from sculptjax.pipeline import enhance_photo_grid, make_enhance_fn, prompt_conds, run_enhance_fn
    from sculptjax.sharding import batch_sharding, pad_batch, replicate, replicated, shard_batch

    base = _tiny_base()
    rng = np.random.default_rng(0)
    H = W = 32
    mask = np.zeros((H, W), np.float32)
    mask[8:24, 10:22] = 1.0
    kw = dict(photo=rng.random((H, W, 3)).astype(np.float32), coarse=rng.random((H, W, 3)).astype(np.float32),
              control_depth=rng.random((H, W)).astype(np.float32), mask=mask, encode=TS.fake_encoder(0))
    cfg = EnhanceConfig(class_name="dog", num_inference_steps=3, mask_dilation=3, use_refiner=False,
                        use_depth_control=False)
    knobs = {"tau_f": [0.0, 0.2, 0.4, 0.6, 0.8, 1.0], "guidance_scale": [5.0, 3.0, 1.0, 5.0, 3.0, 1.0]}
    grid = {k: jnp.asarray(knobs.get(k, [getattr(cfg, k)] * 6), jnp.float32)
            for k in ("tau_f", "tau_A", "guidance_scale", "controlnet_scale")}
    conds, _, _ = prompt_conds(TS.fake_encoder(0), None, cfg, (H, W))
    z0, bg = (jnp.asarray(rng.standard_normal((4, 4, 4)).astype(np.float32)) for _ in range(2))
    params = (base.unet.params, None, None)  # (unet, controlnet, refiner) of run_enhance_fn
    inputs = (z0, bg, jnp.zeros((1, H, W, 3)), jnp.asarray(mask), conds, jax.random.PRNGKey(0))
    images, latents = {}, {}
    for d in (1, 4):
        fn = make_enhance_fn(base, cfg, devices=d)
        images[d] = np.stack([r.image for r in enhance_photo_grid(base, knobs=knobs, cfg=cfg, enhance_fn=fn, **kw)])
        latents[d] = np.asarray(run_enhance_fn(fn, cfg, params, inputs, grid))
    # the program compiled for 4 devices (the one just run: the compilation is cached) and its shardings
    args = replicate(params[:2] + inputs, fn.mesh) + (shard_batch(pad_batch(grid, 8), fn.mesh),)
    compiled = fn.run.lower(*args).compile()
    ins, outs = compiled.input_shardings[0], compiled.output_shardings
    rep, bat = replicated(fn.mesh), batch_sharding(fn.mesh)
    out["grid_inputs_split"] = all(s.is_equivalent_to(bat, 1) for s in jax.tree_util.tree_leaves(ins[8]))
    out["params_replicated"] = all(s.is_equivalent_to(rep, 2) for s in jax.tree_util.tree_leaves(ins[0]))
    out["output_split"] = outs.is_equivalent_to(bat, 4)
    res = fn.run(*args)
    out["result_sharding_devices"] = len(res.sharding.device_set)
    out["result_split"] = res.sharding.is_equivalent_to(bat, 4)
    out["grid_images"] = list(images[4].shape)
    out["grid_latent_rel"] = _max_rel(latents[4], latents[1])
    out["grid_image_abs"] = float(np.abs(images[4] - images[1]).max())
    out["grid_knobs_matter"] = float(np.abs(images[1][0] - images[1][2]).max())


def dreambooth_step(out):
    """One optimizer step over 6 micro-batches on 4 devices (padded to 8) against 1 device."""
    import tiny_sdxl as TS
    from sculptjax.diffusion.dreambooth import DreamBoothConfig, train_dreambooth
    from sculptjax.diffusion.schedules import ScheduleConfig, alphas_cumprod_from_config

    _, _, (module, params) = TS.tiny_unet(micro=True)
    rng = np.random.default_rng(1)
    c = TS.random_cond(rng, 1)
    cond = {"encoder_hidden_states": jnp.asarray(c["text"]), "text_embeds": jnp.asarray(c["text_embeds"]),
            "time_ids": jnp.asarray(c["time_ids"])}
    ac = jnp.asarray(alphas_cumprod_from_config(ScheduleConfig(**TS.SCHEDULER_CONFIG)))
    z = jnp.asarray(rng.standard_normal((8, 8, 4)).astype(np.float32))
    cfg = DreamBoothConfig(steps=1, grad_accumulation=6, learning_rate=1e-3)
    res = {d: train_dreambooth(module, params, z, cond, ac, cfg, jax.random.PRNGKey(3), devices=d) for d in (1, 4)}
    w1, w4 = (jax.tree_util.tree_leaves(res[d].lora.weights) for d in (1, 4))
    out["dreambooth_loss_rel"] = _max_rel(res[4].losses, res[1].losses)
    out["dreambooth_weights_abs"] = max(float(np.abs(np.asarray(a) - np.asarray(b)).max()) for a, b in zip(w4, w1))
    out["dreambooth_moved"] = max(float(np.abs(np.asarray(b)).max()) for b in w1[1::2])


def nerf_steps(out):
    """20 guided NeRF steps (analytic prior) on 2 devices against 1 device: the loss curves."""
    from test_train import _image, pull_to_grey, tiny_config

    from sculptjax.nerf.train import train_guided

    cfg = dataclasses.replace(tiny_config(), steps=20)
    img, m = _image()
    curves = {}
    for d in (1, 2):
        _, hist = train_guided(cfg, img, m, pull_to_grey, progress=False, devices=d)
        curves[d] = np.array([h["total"] for h in hist])
    out["nerf_steps"] = int(curves[2].shape[0])
    out["nerf_loss_rel"] = _max_rel(curves[2], curves[1])
    out["nerf_loss_falls"] = bool(curves[1][-1] < curves[1][0])


def main():
    out = {"devices": jax.device_count()}
    for check in sys.argv[1:] or ("enhancement_grid", "dreambooth_step", "nerf_steps"):
        globals()[check](out)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
