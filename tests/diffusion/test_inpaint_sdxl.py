"""SDXL inpainting (9-channel UNet) against diffusers' StableDiffusionXLInpaintPipeline on a tiny random
pipeline folder loaded through load_pipeline: final latents and decoded image for 10 steps from the same
noise (DDIM and Euler, strength 1 and < 1), the background fill of inpaint_background, and bad input."""

import jax
import numpy as np
import pytest
import torch

import tiny_sdxl as TS
from sculptjax.diffusion import SDXLInpaintConfig, inpaint_background, inpaint_start, sdxl_inpaint
from sculptjax.errors import InputError, WeightsError
from sculptjax.models.pipeline import load_pipeline

pytestmark = pytest.mark.heavy  # collected first (tests/conftest.py)

SIZE, STEPS = 32, 10  # pixels (the tiny VAE downsamples by 2: 16x16 latents), sampling steps
PROMPT = "a photo of a cat sitting on a red chair"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("sdxl_inpaint")
    ref = TS.build_tiny_sdxl_inpaint(root)
    return ref, root, load_pipeline(root / "inpaint")


@pytest.fixture(scope="module")
def base(tiny):
    """The 4-channel SDXL pipeline the inpainting one was built beside."""
    return load_pipeline(tiny[1] / "base")


@pytest.fixture(scope="module")
def inputs():
    r = np.random.default_rng(0)
    image = r.random((SIZE, SIZE, 3)).astype(np.float32)
    mask = np.zeros((SIZE, SIZE), np.float32)
    mask[6:21, 9:27] = 0.8  # soft values: both sides binarise at 0.5
    mask[12, 3] = 0.4
    noise = r.standard_normal((SIZE // 2, SIZE // 2, 4)).astype(np.float32)
    return image, mask, noise


def _rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def _diffusers(ref, monkeypatch, image, mask, noise, **kw):
    """diffusers' inpainting with our noise and the VAE posterior means: (final latents NHWC, image)."""
    import diffusers.pipelines.stable_diffusion_xl.pipeline_stable_diffusion_xl_inpaint as mod

    t_noise = torch.from_numpy(noise.transpose(2, 0, 1)[None].copy())
    monkeypatch.setattr(mod, "randn_tensor", lambda shape, **_: t_noise.clone())
    monkeypatch.setattr(mod, "retrieve_latents", lambda enc, **_: enc.latent_dist.mode())
    seen = {}

    def grab(pipe, i, t, tensors):
        seen["latents"] = tensors["latents"].detach().clone()
        return {}

    with torch.no_grad():
        out = ref(prompt=PROMPT, image=torch.from_numpy(image.transpose(2, 0, 1)[None].copy()),
                  mask_image=torch.from_numpy(mask[None, None].copy()), height=SIZE, width=SIZE,
                  num_inference_steps=STEPS, output_type="np", callback_on_step_end=grab, **kw).images
    return seen["latents"].numpy()[0].transpose(1, 2, 0), out[0]


@pytest.mark.parametrize("scheduler,strength,negative", [("ddim", 1.0, "blurry, low quality"), ("ddim", 0.6, None),
                                                          ("euler", 0.99, None)])
def test_matches_diffusers(tiny, inputs, monkeypatch, scheduler, strength, negative):
    ref, _, pipe = tiny
    if scheduler == "euler":
        from diffusers import DDIMScheduler, EulerDiscreteScheduler

        monkeypatch.setattr(ref, "scheduler", EulerDiscreteScheduler.from_config(ref.scheduler.config))
        pipe = pipe._replace(scheduler_config=dict(ref.scheduler.config, _class_name="EulerDiscreteScheduler"))
        assert not isinstance(ref.scheduler, DDIMScheduler)
    image, mask, noise = inputs
    z_ref, img_ref = _diffusers(ref, monkeypatch, image, mask, noise, strength=strength, guidance_scale=5.0,
                                negative_prompt=negative)
    ours = sdxl_inpaint(pipe, image, mask, prompt=PROMPT, negative_prompt=negative, num_inference_steps=STEPS,
                        strength=strength, guidance_scale=5.0, noise=noise)
    assert ours.latents.shape == (16, 16, 4) and ours.image.shape == (SIZE, SIZE, 3)
    assert _rel(ours.latents, z_ref) <= 1e-4
    assert _rel(ours.image, img_ref) <= 1e-4


def test_strength_cuts_the_schedule_as_diffusers():
    assert inpaint_start(10, 1.0) == (0, True)
    assert inpaint_start(10, 0.99) == (1, False)  # int(9.9) = 9 steps run
    assert inpaint_start(20, 0.6) == (8, False)
    with pytest.raises(InputError, match="runs no step"):
        inpaint_start(10, 0.05)
    with pytest.raises(InputError, match="strength"):
        inpaint_start(10, 1.5)


def test_pipeline_flags_the_inpainting_unet(tiny, base):
    assert tiny[2].is_inpainting and tiny[2].unet.module.config.in_channels == 9
    assert not base.is_inpainting


def test_background_fill_keeps_the_photo_outside_the_hole(tiny, inputs):
    image, mask, _ = inputs
    bg = inpaint_background(image, mask, method="sdxl", dilation=3, weights=str(tiny[1] / "inpaint"), seed=0,
                            prompt="background",
                            sdxl=SDXLInpaintConfig(num_inference_steps=STEPS, size=SIZE))
    hole = np.zeros((SIZE, SIZE), bool)
    hole[5:22, 8:28] = True  # the binarised mask dilated by a 3x3 square
    assert bg.shape == image.shape and bg.dtype == np.float32
    assert np.array_equal(bg[~hole], image[~hole])
    assert np.abs(bg[hole] - image[hole]).mean() > 1e-2
    c = SDXLInpaintConfig(prompt="background")  # inside: sdxl_inpaint of the dilated hole with the config's knobs
    want = sdxl_inpaint(tiny[2], image, hole.astype(np.float32), prompt=c.prompt, negative_prompt=c.negative_prompt,
                        num_inference_steps=STEPS, strength=c.strength, guidance_scale=c.guidance_scale,
                        key=jax.random.PRNGKey(0)).image
    assert np.array_equal(bg[hole], want[hole])


def test_a_photo_off_the_working_size_is_resized_there_and_back(tiny, monkeypatch):
    """The path of every real photo: resized to the working size (longer side ``size``, sides
    multiples of the VAE's downscale), filled there, the fill resized back into the hole. The
    sampler is replaced by a known fill (a horizontal ramp) so that each resize can be checked."""
    import sculptjax.diffusion.inpaint_sdxl as inpaint_sdxl_module

    pipe = tiny[2]
    f = pipe.vae.module.cfg.downscale
    H, W = 45, 30
    seen = {}

    def known_fill(pipe_, image, mask, **kw):
        seen.update(image=image, mask=mask, key=kw["key"])
        h, w = image.shape[:2]
        ramp = np.broadcast_to(((np.arange(w) + 0.5) / w)[None, :, None], (h, w, 3))
        return inpaint_sdxl_module.InpaintResult(image=ramp.astype(np.float32), latents=None)

    monkeypatch.setattr(inpaint_sdxl_module, "sdxl_inpaint", known_fill)
    photo = np.broadcast_to(((np.arange(H) + 0.5) / H)[:, None, None], (H, W, 3)).astype(np.float32)
    mask = np.zeros((H, W), np.float32)
    mask[10:30, 5:20] = 1.0
    bg = inpaint_background(photo, mask, method="sdxl", dilation=1, weights=pipe, seed=3,
                            sdxl=SDXLInpaintConfig(size=32))
    h, w = seen["image"].shape[:2]
    assert (h, w) == (32, 22) and h % f == 0 and w % f == 0  # 45 x 30 scaled by 32 / 45
    # the working photo is the photo resampled: its vertical ramp at the working rows
    rows = (np.arange(h) + 0.5) / h
    np.testing.assert_allclose(seen["image"][2:-2, :, 0], np.broadcast_to(rows[2:-2, None], (h - 4, w)), atol=1e-2)
    # the working mask holds every working pixel whose centre lies in the hole, and nothing far from it
    yc, xc = (np.arange(h)[:, None] + 0.5) * H / h, (np.arange(w)[None, :] + 0.5) * W / w
    inside = (yc >= 10) & (yc < 30) & (xc >= 5) & (xc < 20)
    far = (yc < 10 - 3) | (yc >= 30 + 3) | (xc < 5 - 3) | (xc >= 20 + 3)
    assert set(np.unique(seen["mask"])) <= {0.0, 1.0}
    assert seen["mask"][inside].all() and not seen["mask"][far].any()
    # back at the photo's size: the photo bit for bit outside the hole, the fill resampled inside
    assert bg.shape == (H, W, 3) and bg.dtype == np.float32
    hole = mask > 0.5
    assert np.array_equal(bg[~hole], photo[~hole])
    cols = np.broadcast_to((np.arange(W) + 0.5) / W, (H, W))
    np.testing.assert_allclose(bg[hole][:, 0], cols[hole], atol=2e-2)
    assert np.array_equal(np.asarray(seen["key"]), np.asarray(jax.random.PRNGKey(3)))


def test_bad_input(tiny, base, inputs):
    pipe = tiny[2]
    image, mask, noise = inputs
    with pytest.raises(InputError, match="mask shape"):
        sdxl_inpaint(pipe, image, mask[:16], prompt=PROMPT, noise=noise)
    with pytest.raises(InputError, match="noise shape"):
        sdxl_inpaint(pipe, image, mask, prompt=PROMPT, noise=noise[:8])
    with pytest.raises(WeightsError, match="4 input channels.*inpainting UNet has 9"):
        sdxl_inpaint(base, image, mask, prompt=PROMPT, noise=noise)
    with pytest.raises(InputError, match="weights"):
        inpaint_background(image, mask, method="sdxl", dilation=3)


def test_pipeline_stage_runs_sdxl_when_the_folder_is_found(tiny, inputs, tmp_path):
    from sculptjax.config import load_config
    from sculptjax.io.images import load_image, save_image
    from sculptjax.pipeline.config import PipelineConfig
    from sculptjax.pipeline.inpaint_stage import SDXL_INPAINT_FOLDER, inpaint_method, stage_inpaint
    from sculptjax.pipeline.stages import run_stage

    image, mask, _ = inputs
    (tmp_path / "w").mkdir()
    (tmp_path / "w" / SDXL_INPAINT_FOLDER).symlink_to(tiny[1] / "inpaint")
    cfg = load_config(PipelineConfig, None, [f"enhance.weights={tmp_path / 'w'}", "inpaint.dilation=3",
                                             f"inpaint.sdxl.size={SIZE}", f"inpaint.sdxl.num_inference_steps={STEPS}"])
    method, folder = inpaint_method(cfg)
    assert method == "sdxl" and folder == tmp_path / "w" / SDXL_INPAINT_FOLDER
    files = {"image": str(save_image(tmp_path / "in.png", image)),
             "mask": str(save_image(tmp_path / "m.png", (mask > 0.5).astype(np.float32)))}
    res = run_stage(tmp_path / "run", "inpaint", {"m": 1}, stage_inpaint(cfg, None, files, method, folder))
    assert res.summary == {"method": "sdxl", "source": "sdxl", "weights": str(folder)}
    bg, photo = load_image(res.files["background"])[0], load_image(files["image"])[0]
    assert bg.shape == photo.shape and np.abs(bg - photo).max() > 0.05
    assert np.array_equal(bg[:4], photo[:4])  # rows far from the hole are the photo's
