"""The composed enhancement stage: view rule, ablation switches, end to end on tiny components
(UNet, depth ControlNet, VAE, refiner built with diffusers) with blend-in exactness, bf16 against
fp32, and the CLI."""

import dataclasses
import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tiny_sdxl as TS
from sculptjax.diffusion.enhance import (ABLATIONS, OFFICIAL_NEGATIVE_PROMPT, EnhanceConfig, ablation_config,
                                         select_injection_plan, view_of_azimuth, view_prompts)
from sculptjax.errors import ConfigError, InputError
from tests.models.fast_compile import XLA_PIPELINES

pytestmark = pytest.mark.heavy  # collected first (tests/conftest.py)


@pytest.mark.parametrize("az,view", [(0, "front"), (44.9, "front"), (-44.9, "front"), (45, "side"), (90, "side"),
                                     (135, "side"), (135.1, "back"), (180, "back"), (-170, "back"), (350, "front"),
                                     (-90, "side"), (540, "back")])
def test_view_suffix_rule(az, view):
    assert view_of_azimuth(az) == view
    p, n = view_prompts("a photo of sks dog", OFFICIAL_NEGATIVE_PROMPT, az)
    assert p == f"a photo of sks dog, {view} view"
    assert n == ("" if view == "back" else OFFICIAL_NEGATIVE_PROMPT)


def test_ablations_and_injection_layer_selection():
    from sculptjax.models.unet import UNet2DCondition
    from sculptjax.models.unet_config import UNetConfig

    # the injection sites are a function of the config alone: no weights to build and load
    sites = UNet2DCondition(UNetConfig.from_dict(TS.UNET_CONFIG)).site_names()
    ours = select_injection_plan(sites, EnhanceConfig())
    assert ours.resnets == ("up_blocks.0.resnets.0", "up_blocks.0.resnets.1", "up_blocks.0.resnets.2")
    assert ours.attentions == sites["attentions"]  # every decoder self-attention
    for name in ABLATIONS:
        ablation_config(name)
    assert select_injection_plan(sites, ablation_config("no_feature_injection")).resnets == ()
    assert select_injection_plan(sites, ablation_config("no_attention_injection")).attentions == ()
    db = select_injection_plan(sites, ablation_config("dreambooth"))
    assert db.resnets == () and db.attentions == ()
    assert len(select_injection_plan(sites, ablation_config("inject_up01_resnets")).resnets) == 6
    with pytest.raises(ConfigError, match="unknown ablation"):
        ablation_config("nope")
    with pytest.raises(ConfigError, match="match no resnet"):
        select_injection_plan(sites, EnhanceConfig(feature_layers=("down_blocks.9",)))
    with pytest.raises(ConfigError, match="tau_f"):
        EnhanceConfig(tau_f=1.5)


@functools.lru_cache(maxsize=None)
def _models():
    """(base, refiner, controlnet) tiny pipelines, built once for the module's tests."""
    from sculptjax.models.pipeline import Component, Pipeline

    _, _, (um, up) = TS.tiny_unet(micro=True)
    vm, vp = TS.tiny_vae()
    sched = dict(TS.SCHEDULER_CONFIG, _class_name="DDIMScheduler")
    base = Pipeline(Component(um, up), Component(vm, vp), None, None, None, None, None, sched, {}, Path("tiny"))
    rm, rp = TS.tiny_refiner_unet()
    euler = dict(TS.SCHEDULER_CONFIG, _class_name="EulerDiscreteScheduler")
    refiner = Pipeline(Component(rm, rp), None, None, None, None, None, None, euler, {}, Path("tiny-refiner"))
    return base, refiner, Component(*TS.tiny_micro_controlnet())


H = W = 64
CFG = EnhanceConfig(class_name="dog", num_inference_steps=10, mask_dilation=9, azimuth=170.0)
GRID_TAUS, GRID_SCALES = [0.0, 0.4, 1.0], [5.0, 3.0, 5.0]


@pytest.fixture(scope="module", params=XLA_PIPELINES)
def enhanced(request):
    """One enhancement program (ControlNet, refiner, ``CFG``'s 10 steps) built with ``make_enhance_fn``
    and run once over the knob grid, its three single settings and another seed and class, counting
    the traces of ``enhance_base_latents``. Compiling the program dominates this module's time, so the
    end-to-end test reuses the same program (its single run hits the compilation of the grid's
    single settings) instead of compiling its own. The program compiles under XLA:CPU's cheap
    optimisation pipeline in `make test` (less compile time) and the default one in
    `make test-slow`: the checks compare runs of that one program and a select (blend-in)."""
    import sculptjax.pipeline.enhance_fn as EF
    from sculptjax.pipeline.enhance_images import enhance_photo, enhance_photo_grid

    base, refiner, controlnet = _models()
    r = np.random.default_rng(0)
    photo, coarse = r.random((H, W, 3)).astype(np.float32), r.random((H, W, 3)).astype(np.float32)
    depth = r.random((H, W)).astype(np.float32)
    mask = np.zeros((H, W), np.float32)
    mask[24:40, 20:44] = 1.0
    kw = dict(photo=photo, coarse=coarse, control_depth=depth, mask=mask, controlnet=controlnet, refiner=refiner,
              encode=TS.fake_encoder(0), refiner_encode=TS.fake_encoder(1))
    traces, counts = [], {}
    real = EF.enhance_base_latents
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(EF, "enhance_base_latents", lambda *a, **k: traces.append(1) or real(*a, **k))
        fn = EF.make_enhance_fn(base, CFG, controlnet=controlnet, refiner=refiner, compiler_options=request.param)
        grid = enhance_photo_grid(base, knobs={"tau_f": GRID_TAUS, "guidance_scale": GRID_SCALES}, cfg=CFG,
                                  enhance_fn=fn, **kw)
        counts["grid"] = len(traces)
        singles = [enhance_photo(base, cfg=dataclasses.replace(CFG, tau_f=t, guidance_scale=g), enhance_fn=fn, **kw)
                   for t, g in zip(GRID_TAUS, GRID_SCALES)]
        counts["singles"] = len(traces)
        enhance_photo(base, cfg=dataclasses.replace(CFG, seed=7, class_name="cat"), enhance_fn=fn, **kw)
        counts["other_seed"] = len(traces)
    return dict(base=base, refiner=refiner, controlnet=controlnet, fn=fn, kw=kw, grid=grid, singles=singles,
                counts=counts)


def test_enhance_end_to_end_blend_in_is_exact(enhanced):
    from sculptjax.diffusion.blend import latent_mask
    from sculptjax.pipeline.enhance_fn import TRACED_KNOBS, run_enhance_fn
    from sculptjax.pipeline.enhance_images import enhance_photo, image_latent, prompt_conds

    base, refiner, controlnet, fn, kw = (enhanced[k] for k in ("base", "refiner", "controlnet", "fn", "kw"))
    photo, coarse, depth, mask = (kw[k] for k in ("photo", "coarse", "control_depth", "mask"))
    cfg = CFG
    out = enhance_photo(base, cfg=cfg, enhance_fn=fn, **kw)
    assert out.image.shape == (H, W, 3) and np.isfinite(out.image).all()
    assert out.prompt == "a photo of sks dog, back view" and out.negative_prompt == ""
    # outside the dilated mask the final latent is the background's latent exactly: re-encode the
    # same way and check through the latent path (the decode of identical latents is identical)
    conds, _, _ = prompt_conds(kw["encode"], kw["refiner_encode"], cfg, (H, W))
    z0, bg = image_latent(base.vae, coarse), image_latent(base.vae, out.background)
    img = jnp.asarray(np.repeat(depth[None, ..., None], 3, -1))
    grid = {k: jnp.asarray([float(getattr(cfg, k))], jnp.float32) for k in TRACED_KNOBS}
    params = (base.unet.params, controlnet.params, refiner.unet.params)
    inputs = (z0, bg, img, jnp.asarray(mask), conds, jax.random.PRNGKey(cfg.seed))
    z = np.asarray(run_enhance_fn(fn, cfg, params, inputs, grid))[0]
    m = np.asarray(latent_mask(jnp.asarray(mask), (8, 8), 9), bool)
    assert 0 < m.sum() < 64
    np.testing.assert_array_equal(z[~m], np.asarray(bg)[~m])
    assert np.abs(z[m] - np.asarray(bg)[m]).max() > 1e-3
    # the background inpainting kept the photo outside the (dilated) hole
    far = np.ones((H, W), bool)
    far[19:45, 15:49] = False
    np.testing.assert_array_equal(out.background[far], photo[far])


def _in_dtype(component, dtype):
    """The component computing in ``dtype``, its floating parameters rounded to it on the host (what
    the loaders give for that precision): cast by JAX, every distinct leaf shape would compile a
    conversion program of its own."""
    from sculptjax.models.pipeline import Component

    def leaf(a):
        a = np.asarray(a)
        return jax.device_put(a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a)

    return Component(component.module.clone(dtype=dtype), jax.tree_util.tree_map(leaf, component.params))


def _perturbed(models, seed, u):
    """(base, refiner, controlnet) with every floating parameter multiplied by 1 + d, d ~ U[-u, u]
    (float32), drawn on the host: drawn by JAX, every distinct leaf shape compiles programs of its
    own, more compile time than the perturbed runs take."""
    from sculptjax.models.pipeline import Component

    rng = np.random.default_rng(seed)

    def jitter(c):
        def leaf(a):
            a = np.asarray(a)
            return jax.device_put(a * (1.0 + rng.uniform(-u, u, a.shape)).astype(a.dtype))

        return Component(c.module, jax.tree_util.tree_map(leaf, c.params))

    base, refiner, cn = models
    return base._replace(unet=jitter(base.unet), vae=jitter(base.vae)), refiner._replace(unet=jitter(refiner.unet)), \
        jitter(cn)


def _rel_l2(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def test_bf16_enhancement_within_twice_the_bf16_weight_noise_spread(enhanced):
    """The whole tiny enhancement (depth-ControlNet DDIM inversion, PnP sampling with injection,
    blend-in, the refiner handoff, ``CFG``'s 10 steps) in bf16 against the fp32 one: the bf16 models
    are the fp32 ones with their parameters rounded to bf16 and ``dtype=bfloat16``.

    The bound on the decoded image, relative L2 against the fp32 image. A bf16 run is the fp32 run
    with two kinds of relative perturbations of at most bf16's unit roundoff u = 2^-8: every weight
    rounded, and every network op's output rounded (the float32 parts of the policy, the latents,
    scheduler, CFG and blend-in, add none). How far such perturbations move the decoded image
    depends on the trajectory (the inversion, the CFG amplification, the refiner), so the test
    measures it: the spread S is the largest relative L2 distance to the fp32 image of fp32 runs
    whose weights are multiplied by 1 + d, d uniform in [-u, u] (two draws). To first order the
    image error is linear in the perturbations, and the activations' roundings are perturbations
    of the same relative size at the outputs of the same layers, so the bf16 error is at most the
    weights' share plus the activations' share: ``err <= 2 S``. Too loose a network (a bf16 op that
    loses more than bf16's digits, a float32 island left in bf16) breaks it; so would a trajectory
    that amplifies errors differently from weight noise, which is what the factor 2 leaves room
    for. The fp32 runs are the module's one compiled program: the perturbed weights are its
    parameters."""
    from sculptjax.pipeline.enhance_images import enhance_photo

    fn, kw = enhanced["fn"], enhanced["kw"]
    m32 = (enhanced["base"], enhanced["refiner"], enhanced["controlnet"])

    def run(models, enhance_fn=None):
        base, refiner, cn = models
        return enhance_photo(base, cfg=CFG, enhance_fn=enhance_fn, **dict(kw, refiner=refiner, controlnet=cn)).image

    img32 = run(m32, fn)
    u = 2.0 ** -8  # bf16's unit roundoff: 8 significant bits
    spread = max(_rel_l2(run(_perturbed(m32, seed, u), fn), img32) for seed in (1, 2))
    bf16 = jnp.bfloat16
    base, refiner, cn = m32
    m16 = (base._replace(unet=_in_dtype(base.unet, bf16), vae=_in_dtype(base.vae, bf16)),
           refiner._replace(unet=_in_dtype(refiner.unet, bf16)), _in_dtype(cn, bf16))
    img16 = run(m16)
    err = _rel_l2(img16, img32)
    assert img16.dtype == np.float32 and np.isfinite(img16).all()
    assert 1e-4 < spread < 0.5  # the weight noise moves the image, and not beyond recognition
    assert err > 1e-4  # the bf16 run is not the fp32 run
    assert err <= 2 * spread, f"bf16 image error {err:.3e} > 2 x spread {spread:.3e}"


def test_enhance_input_errors(rng):
    from sculptjax.pipeline.enhance_images import enhance_photo

    base, _, _ = _models()
    img = np.zeros((64, 64, 3), np.float32)
    with pytest.raises(InputError, match="mask shape"):
        enhance_photo(base, photo=img, coarse=img, control_depth=img[..., 0], mask=np.zeros((8, 8)),
                      cfg=EnhanceConfig(), encode=TS.fake_encoder(0))
    with pytest.raises(InputError, match="multiples of 8"):
        enhance_photo(base, photo=img[:60], coarse=img[:60], control_depth=img[:60, :, 0], mask=np.zeros((60, 64)),
                      cfg=EnhanceConfig(), encode=TS.fake_encoder(0))


def test_cli_without_weights_names_folders_and_exits_2(tmp_path, capsys):
    import subprocess
    import sys

    from PIL import Image

    from sculptjax.cli import main

    img = tmp_path / "p.png"
    Image.fromarray((np.random.default_rng(0).random((64, 64, 3)) * 255).astype(np.uint8)).save(img)
    out = tmp_path / "out"
    args = ["enhance", "--input", str(img), "--coarse", str(img), "--depth", str(img), "--mask", str(img),
            "--class", "dog", "--out", str(out)]
    # the real command once (a process exits 2 without a traceback) ...
    r = subprocess.run([sys.executable, "-m", "sculptjax.cli"] + args + ["--weights", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    assert "stable-diffusion-xl-base-1.0" in r.stderr and "controlnet-depth-sdxl-1.0" in r.stderr
    assert "stable-diffusion-xl-refiner-1.0" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()  # nothing written
    # ... the other cases through the same entry point in-process (no interpreter start per case)
    rc, err = main(args + ["use_refiner=false", "use_depth_control=false"]), capsys.readouterr().err
    assert rc == 2 and "refiner" not in err.split("must hold")[1].split("Weights")[0]
    rc, err = main(args + ["tau_A=3"]), capsys.readouterr().err
    assert rc == 2 and "tau_A" in err


def test_refiner_handoff_matches_euler_sampler_and_blends(key):
    """refine = the shared Euler CFG loop started from the VP->VE converted latent; with a blend-in
    the clean result equals the background outside the mask."""
    import pnp_standin as S
    from sculptjax.diffusion.euler import euler_schedule
    from sculptjax.diffusion.pnp import BlendIn
    from sculptjax.diffusion.refiner import base_steps, handoff_cutoff, refine, refiner_start_index
    from sculptjax.diffusion.sampling import euler_sample
    from sculptjax.diffusion.schedules import discrete_timesteps

    p = S.init(key)
    eps = S.make_unet_fn(p)
    fn = lambda x, t, c: eps(x, t, c)  # noqa: E731
    N = 20
    cut = handoff_cutoff(1000, 0.9)
    assert cut == 100
    assert base_steps(discrete_timesteps(S.SDXL_SCHEDULE, N), cut) == 18  # 951..101
    es = euler_schedule(S.SDXL_SCHEDULE, N)
    start = refiner_start_index(discrete_timesteps(S.SDXL_SCHEDULE, N, dtype=np.float32), cut)
    assert float(es.timesteps[start]) == 51.0
    z = jax.random.normal(jax.random.PRNGKey(1), (4, 4, S.C))
    c, u = S.text(jax.random.PRNGKey(2)), S.text(jax.random.PRNGKey(3))
    ours = refine(fn, es, z, c, u, start_index=start, guidance_scale=4.0)
    s0 = float(es.sigmas[start])
    ref = euler_sample(fn, es, z[None] * np.sqrt(s0 ** 2 + 1), c, u, guidance_scale=4.0, start_index=start).sample[0]
    np.testing.assert_allclose(np.asarray(ours), np.asarray(ref), rtol=1e-5, atol=1e-5)
    bg = jax.random.normal(jax.random.PRNGKey(4), (4, 4, S.C))
    mask = jnp.zeros((4, 4)).at[:2].set(1.0)
    out = np.asarray(refine(fn, es, z, c, u, start_index=start, blend=BlendIn(mask, bg, jax.random.PRNGKey(5))))
    np.testing.assert_array_equal(out[2:], np.asarray(bg)[2:])
    assert np.abs(out[:2] - np.asarray(bg)[:2]).max() > 1e-3


def test_knob_grid_is_one_compiled_vmapped_call_equal_to_single_runs(enhanced):
    from sculptjax.pipeline.enhance_images import enhance_photo, enhance_photo_grid

    base, fn, kw, grid, singles, counts = (enhanced[k] for k in ("base", "fn", "kw", "grid", "singles", "counts"))
    cfg = CFG
    assert counts["grid"] == 1 and len(grid) == 3  # one trace (one compilation) for the whole grid
    for k in range(len(GRID_TAUS)):
        np.testing.assert_allclose(grid[k].image, singles[k].image, atol=1e-4)  # vmapped matmuls round differently
    assert counts["singles"] == 2  # the three single runs share one compilation (another seed would too)
    assert counts["other_seed"] == 2
    with pytest.raises(ConfigError, match="num_inference_steps"):  # the program is for 10 steps
        enhance_photo(base, cfg=dataclasses.replace(cfg, num_inference_steps=3), enhance_fn=fn, **kw)
    assert np.abs(grid[0].image - grid[2].image).max() > 1e-4  # the knob matters
    with pytest.raises(InputError, match="traced knobs"):
        enhance_photo_grid(base, knobs={"num_inference_steps": [2]}, cfg=cfg, enhance_fn=fn, **kw)
