"""load_pipeline on a tiny SDXL pipeline folder written by diffusers, SDXL prompt encoding, and the
10-step classifier-free-guided DDIM loop against StableDiffusionXLPipeline (output_type='latent')."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from sculptjax.diffusion import ScheduleConfig, ddim_sample, ddim_schedule
from sculptjax.errors import ConfigError, MissingWeightsError
from sculptjax.models.pipeline import (encode_prompt_sdxl, load_pipeline, sdxl_conditioning, sdxl_time_ids,
                                       unet_eps_fn)
from tests.models.fast_compile import jit

pytestmark = pytest.mark.heavy  # collected first (tests/conftest.py)

CORPUS = ["a photo of a cat sitting on a red chair", "an astronaut riding a horse on the moon",
          "the clay creature raises its left arm, highly detailed", "blurry, low quality, deformed"] * 10


def _tokenizer(folder, pad):
    """A tiny CLIP BPE (tokenizers library) saved as transformers' CLIPTokenizer."""
    from tokenizers import Regex, Tokenizer, normalizers, pre_tokenizers, trainers
    from tokenizers.models import BPE
    from transformers import CLIPTokenizer

    tok = Tokenizer(BPE(continuing_subword_prefix="", end_of_word_suffix="</w>", unk_token="<|endoftext|>"))
    tok.normalizer = normalizers.Sequence([normalizers.NFC(), normalizers.Replace(Regex(r"\s+"), " "),
                                           normalizers.Lowercase()])
    tok.pre_tokenizer = pre_tokenizers.Sequence([
        pre_tokenizers.Split(Regex(r"""'s|'t|'re|'ve|'m|'ll|'d|[\p{L}]+|[\p{N}]|[^\s\p{L}\p{N}]+"""),
                             behavior="removed", invert=True),
        pre_tokenizers.ByteLevel(add_prefix_space=False)])
    trainer = trainers.BpeTrainer(vocab_size=300, special_tokens=["!", "<|endoftext|>", "<|startoftext|>"],
                                  end_of_word_suffix="</w>", initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
                                  show_progress=False)
    tok.train_from_iterator(CORPUS, trainer)
    folder.mkdir(parents=True)
    tok.model.save(str(folder))
    return CLIPTokenizer.from_pretrained(str(folder), pad_token=pad, model_max_length=77)


def _perturb(model, seed):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "norm" in name or name.endswith("bias"):
                p.add_(0.05 * torch.randn(p.shape, generator=g))
    return model.eval()


def build_tiny_sdxl(root):
    """Tiny random SDXL components (diffusers' own test sizes) -> StableDiffusionXLPipeline saved at root."""
    from diffusers import AutoencoderKL, DDIMScheduler, StableDiffusionXLPipeline, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel, CLIPTextModelWithProjection

    torch.manual_seed(0)
    unet = UNet2DConditionModel(
        block_out_channels=(32, 64), layers_per_block=2, sample_size=16, in_channels=4, out_channels=4,
        down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"), up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"),
        attention_head_dim=(2, 4), use_linear_projection=True, addition_embed_type="text_time",
        addition_time_embed_dim=8, transformer_layers_per_block=(1, 2), projection_class_embeddings_input_dim=80,
        cross_attention_dim=64, norm_num_groups=8)
    vae = AutoencoderKL(block_out_channels=(16, 32), in_channels=3, out_channels=3, latent_channels=4,
                        down_block_types=("DownEncoderBlock2D",) * 2, up_block_types=("UpDecoderBlock2D",) * 2,
                        norm_num_groups=8, sample_size=32, scaling_factor=0.13025)
    sched = DDIMScheduler(beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear", clip_sample=False,
                          set_alpha_to_one=False, steps_offset=1, timestep_spacing="leading")
    tcfg = dict(bos_token_id=2, eos_token_id=1, pad_token_id=1, hidden_size=32, intermediate_size=37,
                layer_norm_eps=1e-5, num_attention_heads=4, num_hidden_layers=3, vocab_size=300,
                max_position_embeddings=77)
    te = CLIPTextModel(CLIPTextConfig(**tcfg, hidden_act="quick_gelu"))
    te2 = CLIPTextModelWithProjection(CLIPTextConfig(**tcfg, hidden_act="gelu", projection_dim=32))
    pipe = StableDiffusionXLPipeline(
        vae=_perturb(vae, 1), text_encoder=_perturb(te, 2), tokenizer=_tokenizer(root.parent / "tok1", "<|endoftext|>"),
        text_encoder_2=_perturb(te2, 3), tokenizer_2=_tokenizer(root.parent / "tok2", "!"), unet=_perturb(unet, 4),
        scheduler=sched, force_zeros_for_empty_prompt=True)
    pipe.set_progress_bar_config(disable=True)
    pipe.save_pretrained(root)
    return pipe


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("sdxl") / "pipe"
    ref = build_tiny_sdxl(root)
    return ref, root, load_pipeline(root)


def _rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def test_components_loaded(tiny):
    _, root, pipe = tiny
    assert pipe.unet is not None and pipe.vae is not None and pipe.controlnet is None
    assert pipe.text_encoder.module.cfg.with_projection is False
    assert pipe.text_encoder_2.module.cfg.with_projection is True
    assert pipe.tokenizer.pad_token == "<|endoftext|>" and pipe.tokenizer_2.pad_token == "!"
    assert pipe.scheduler_config["steps_offset"] == 1 and pipe.force_zeros_for_empty_prompt


@pytest.mark.parametrize("negative", [None, "blurry, low quality"])
def test_encode_prompt_matches(tiny, negative):
    ref, _, pipe = tiny
    prompts = ["a photo of a cat", "the clay creature raises its left arm"]
    with torch.no_grad():
        r = ref.encode_prompt(prompts, device="cpu", num_images_per_prompt=1, do_classifier_free_guidance=True,
                              negative_prompt=[negative] * 2 if negative else None)
    o = encode_prompt_sdxl(pipe, prompts, [negative] * 2 if negative else None)
    assert o.prompt_embeds.shape == (2, 77, 64) and o.pooled_prompt_embeds.shape == (2, 32)
    assert _rel(o.prompt_embeds, r[0].numpy()) <= 1e-4
    assert _rel(o.pooled_prompt_embeds, r[2].numpy()) <= 1e-4
    if negative is None:
        assert not np.any(np.asarray(o.negative_prompt_embeds)) and not np.any(np.asarray(r[1].numpy()))
    else:
        assert _rel(o.negative_prompt_embeds, r[1].numpy()) <= 1e-4
        assert _rel(o.negative_pooled_prompt_embeds, r[3].numpy()) <= 1e-4


def test_long_prompt_warns(tiny):
    _, _, pipe = tiny
    with pytest.warns(UserWarning, match="truncated"):
        o = encode_prompt_sdxl(pipe, "a photo of a cat sitting on a red chair " * 20, do_classifier_free_guidance=False)
    assert o.prompt_embeds.shape == (1, 77, 64) and o.negative_prompt_embeds is None


def test_ten_step_cfg_ddim_matches_sdxl_pipeline(tiny, rng):
    ref, _, pipe = tiny
    prompts = ["a photo of a cat", "an astronaut riding a horse"]
    h = w = 32  # image size; latents are (h/2, w/2) for this 2-level VAE
    lat = rng.standard_normal((2, 4, h // 2, w // 2)).astype(np.float32)
    with torch.no_grad():
        out = ref(prompts, negative_prompt=["blurry", "low quality"], num_inference_steps=10, guidance_scale=5.0,
                  latents=torch.from_numpy(lat), height=h, width=w, output_type="latent").images
    emb = encode_prompt_sdxl(pipe, prompts, ["blurry", "low quality"])
    cond, uncond = sdxl_conditioning(emb, sdxl_time_ids((h, w), (0, 0), (h, w)))
    sched = ddim_schedule(ScheduleConfig.from_dict(pipe.scheduler_config), 10)
    eps_fn = unet_eps_fn(pipe.unet)
    run = jit(lambda x, c, u, g: ddim_sample(eps_fn, sched, x, c, u, guidance_scale=g).sample)
    x = run(jnp.asarray(lat.transpose(0, 2, 3, 1)), cond, uncond, 5.0)
    assert _rel(x, out.permute(0, 2, 3, 1).numpy()) <= 1e-4
    # the guidance scale is traced: another value reuses the compilation and changes the result
    x2 = run(jnp.asarray(lat.transpose(0, 2, 3, 1)), cond, uncond, 1.0)
    assert _rel(x2, x) > 1e-3


def test_bad_pipeline_folders(tiny, tmp_path):
    _, root, _ = tiny
    with pytest.raises(MissingWeightsError, match="model_index.json"):
        load_pipeline(tmp_path)
    idx = json.loads((root / "model_index.json").read_text())
    (tmp_path / "model_index.json").write_text(json.dumps(idx))
    with pytest.raises(MissingWeightsError, match="unet"):
        load_pipeline(tmp_path)
    (tmp_path / "model_index.json").write_text(json.dumps(dict(idx, unet=[None, None])))
    with pytest.raises(ConfigError, match="unet"):
        load_pipeline(tmp_path)
    with pytest.raises(MissingWeightsError, match="not on this machine"):
        load_pipeline("nobody/no-such-sdxl-repo")


def test_refiner_layout_and_sd1_encoding(tiny, tmp_path):
    """A refiner-style folder (no first text encoder, text_encoder: [null, null]) loads and encodes
    like diffusers' img2img pipeline; SD 1.x-style encoding is the last hidden state."""
    from diffusers import StableDiffusionXLImg2ImgPipeline

    ref, _, pipe = tiny
    r2 = StableDiffusionXLImg2ImgPipeline(vae=ref.vae, text_encoder=None, tokenizer=None,
                                          text_encoder_2=ref.text_encoder_2, tokenizer_2=ref.tokenizer_2,
                                          unet=ref.unet, scheduler=ref.scheduler, requires_aesthetics_score=True,
                                          force_zeros_for_empty_prompt=False)
    r2.save_pretrained(tmp_path / "refiner")
    p2 = load_pipeline(tmp_path / "refiner")
    assert p2.text_encoder is None and p2.tokenizer is None and not p2.force_zeros_for_empty_prompt
    with torch.no_grad():
        r = r2.encode_prompt(["a photo of a cat"], device="cpu", num_images_per_prompt=1,
                             do_classifier_free_guidance=True)
    o = encode_prompt_sdxl(p2, ["a photo of a cat"])
    assert o.prompt_embeds.shape == (1, 77, 32)
    for a, b in zip(o, r):
        assert _rel(a, b.numpy()) <= 1e-4
    from sculptjax.models.pipeline import encode_prompt

    ids = ref.tokenizer(["a photo of a cat"], padding="max_length", max_length=77, truncation=True,
                        return_tensors="pt").input_ids
    with torch.no_grad():
        want = ref.text_encoder(ids).last_hidden_state.numpy()
    assert _rel(encode_prompt(pipe.tokenizer, pipe.text_encoder, "a photo of a cat"), want) <= 1e-4


def test_repo_id_from_local_cache(tiny, tmp_path, monkeypatch):
    """A repo id resolves through the local Hugging Face cache layout (offline), for the pipeline and
    for a single component inside it."""
    from sculptjax.models.vae import load_vae

    _, root, pipe = tiny
    snap = tmp_path / "hub" / "models--tiny--sdxl" / "snapshots" / "0123abc"
    snap.parent.mkdir(parents=True)
    snap.symlink_to(root, target_is_directory=True)
    (tmp_path / "hub" / "models--tiny--sdxl" / "refs").mkdir()
    (tmp_path / "hub" / "models--tiny--sdxl" / "refs" / "main").write_text("0123abc")
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    _, vparams = load_vae("tiny/sdxl")
    for a, b in zip(jax.tree_util.tree_leaves(vparams), jax.tree_util.tree_leaves(pipe.vae.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    p2 = load_pipeline("tiny/sdxl")
    assert p2.folder == snap and p2.tokenizer_2.pad_token == "!"
