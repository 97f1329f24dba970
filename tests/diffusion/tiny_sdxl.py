"""Tiny random SDXL-like components built with diffusers (CPU torch), saved and reloaded through
sculptjax's loaders, plus the model-function adapters the diffusion algorithms take."""

import functools
import tempfile

import jax.numpy as jnp
import numpy as np
import torch

UNET_CONFIG = dict(
    sample_size=8, in_channels=4, out_channels=4, block_out_channels=(32, 64), layers_per_block=2,
    down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"), up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"),
    cross_attention_dim=32, attention_head_dim=(2, 4), transformer_layers_per_block=(1, 2), norm_num_groups=8,
    addition_embed_type="text_time", addition_time_embed_dim=8, projection_class_embeddings_input_dim=80,
    use_linear_projection=True)
SCHEDULER_CONFIG = dict(beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear", clip_sample=False,
                        set_alpha_to_one=False, steps_offset=1, timestep_spacing="leading")
L, D, P = 5, 32, 32  # text tokens, cross-attention dim, pooled text dim


MICRO_UNET_CONFIG = dict(UNET_CONFIG, block_out_channels=(16, 32), layers_per_block=1,
                         transformer_layers_per_block=(1, 1), attention_head_dim=(2, 2))


@functools.lru_cache(maxsize=None)
def tiny_unet(seed: int = 0, micro: bool = False):
    """(torch UNet2DConditionModel, saved folder, (flax module, params) loaded through load_unet).

    ``micro``: an even smaller config (one layer per block) for training tests."""
    from diffusers import UNet2DConditionModel

    from sculptjax.models.load_unet import load_unet

    torch.manual_seed(seed)
    m = UNet2DConditionModel(**(MICRO_UNET_CONFIG if micro else UNET_CONFIG)).eval()
    # diffusers zero-initialises conv_out; give every weight a random value so outputs are not trivial
    with torch.no_grad():
        for p in m.parameters():
            if float(p.abs().max()) == 0.0:
                p.normal_(0.0, 0.05)
    d = tempfile.mkdtemp(prefix="tiny_sdxl_unet_")
    m.save_pretrained(d)
    return m, d, load_unet(d)


def random_cond(rng, b):
    """SDXL conditioning for b streams: numpy dict with text (b, L, D), text_embeds (b, P), time_ids (b, 6)."""
    return {"text": rng.standard_normal((b, L, D)).astype(np.float32),
            "text_embeds": rng.standard_normal((b, P)).astype(np.float32),
            "time_ids": (rng.random((b, 6)) * 64).astype(np.float32)}


def to_jax_cond(c):
    return {"text": jnp.asarray(c["text"]), "added": {"text_embeds": jnp.asarray(c["text_embeds"]),
                                                      "time_ids": jnp.asarray(c["time_ids"])}}


def make_unet_fn(module, params):
    """unet_fn(x, t, cond, *, down_residuals, mid_residual, injection) over the flax UNet."""
    def unet_fn(x, t, cond, *, down_residuals=None, mid_residual=None, injection=None):
        return module.apply({"params": params}, x, t, cond["text"], added_cond=cond["added"],
                            down_residuals=down_residuals, mid_residual=mid_residual, injection=injection)
    return unet_fn


def torch_unet_call(m, x_nchw, t, c, **kw):
    return m(torch.from_numpy(x_nchw), int(t), torch.from_numpy(c["text"]),
             added_cond_kwargs={"text_embeds": torch.from_numpy(c["text_embeds"]),
                                "time_ids": torch.from_numpy(c["time_ids"])}, **kw).sample


@functools.lru_cache(maxsize=None)
def tiny_controlnet(seed: int = 1):
    """(torch ControlNetModel from the tiny UNet, folder, (flax module, params) via load_controlnet)."""
    from diffusers import ControlNetModel

    from sculptjax.models.load_unet import load_controlnet

    m, _, _ = tiny_unet()
    torch.manual_seed(seed)
    cn = ControlNetModel.from_unet(m, conditioning_embedding_out_channels=(8, 16, 16, 32)).eval()
    with torch.no_grad():  # the zero convolutions start at zero: randomise them so control matters
        for p in cn.parameters():
            if float(p.abs().max()) == 0.0:
                p.normal_(0.0, 0.05)
    d = tempfile.mkdtemp(prefix="tiny_sdxl_controlnet_")
    cn.save_pretrained(d)
    return cn, d, load_controlnet(d)


def make_control_fn(module, params):
    def control_fn(x, t, cond, image, scale):
        return module.apply({"params": params}, x, t, cond["text"], image, conditioning_scale=scale,
                            added_cond=cond["added"])
    return control_fn


@functools.lru_cache(maxsize=None)
def tiny_refiner_unet(seed: int = 2):
    """A micro UNet with the refiner's 5 micro-conditioning ids (projection 32 + 5 * 8)."""
    from diffusers import UNet2DConditionModel

    from sculptjax.models.load_unet import load_unet

    torch.manual_seed(seed)
    m = UNet2DConditionModel(**dict(MICRO_UNET_CONFIG, projection_class_embeddings_input_dim=72)).eval()
    d = tempfile.mkdtemp(prefix="tiny_refiner_unet_")
    m.save_pretrained(d)
    return load_unet(d)


@functools.lru_cache(maxsize=None)
def tiny_vae(seed: int = 3):
    """A diffusers AutoencoderKL with the SD downscale of 8, loaded through load_vae."""
    from diffusers import AutoencoderKL

    from sculptjax.models.vae import load_vae

    torch.manual_seed(seed)
    v = AutoencoderKL(block_out_channels=(8, 16, 16, 16), down_block_types=("DownEncoderBlock2D",) * 4,
                      up_block_types=("UpDecoderBlock2D",) * 4, latent_channels=4, norm_num_groups=4,
                      layers_per_block=1, sample_size=64).eval()
    d = tempfile.mkdtemp(prefix="tiny_vae_")
    v.save_pretrained(d)
    return load_vae(d)


def fake_encoder(seed: int):
    """encode(prompt, negative, cfg_on) -> SDXLPromptEmbeds: deterministic embeddings per prompt text."""
    import zlib

    from sculptjax.models.pipeline import SDXLPromptEmbeds

    def emb(text):
        r = np.random.default_rng(zlib.crc32(text.encode()) + seed)
        return (jnp.asarray(r.standard_normal((1, L, D)).astype(np.float32)),
                jnp.asarray(r.standard_normal((1, P)).astype(np.float32)))

    def encode(prompt, negative, cfg_on):
        pe, pp = emb(prompt)
        if not cfg_on:
            return SDXLPromptEmbeds(pe, None, pp, None)
        ne, npool = emb(negative or "")
        return SDXLPromptEmbeds(pe, ne, pp, npool)

    return encode


def build_tiny_sdxl_inpaint(root):
    """A tiny random StableDiffusionXLInpaintPipeline (9-channel UNet, VAE with downscale 2, both text
    encoders and tokenizers, DDIM) saved at ``root / 'inpaint'``; the 4-channel base pipeline of
    ``tests/models/test_pipeline_loader.py`` is saved at ``root / 'base'``. Returns the torch pipeline."""
    import importlib.util
    from pathlib import Path

    from diffusers import StableDiffusionXLInpaintPipeline, UNet2DConditionModel

    path = Path(__file__).resolve().parents[1] / "models" / "test_pipeline_loader.py"
    spec = importlib.util.spec_from_file_location("_tiny_sdxl_pipeline_builder", path)
    builder = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(builder)
    base = builder.build_tiny_sdxl(root / "base")
    torch.manual_seed(5)
    unet = UNet2DConditionModel(**dict(MICRO_UNET_CONFIG, in_channels=9, sample_size=16, cross_attention_dim=64))
    with torch.no_grad():
        for p in unet.parameters():
            if float(p.abs().max()) == 0.0:
                p.normal_(0.0, 0.05)
    comps = {k: v for k, v in base.components.items() if k in ("vae", "text_encoder", "text_encoder_2", "tokenizer",
                                                                 "tokenizer_2", "scheduler")}
    pipe = StableDiffusionXLInpaintPipeline(unet=unet.eval(), add_watermarker=False, force_zeros_for_empty_prompt=True,
                                            **comps)
    pipe.set_progress_bar_config(disable=True)
    pipe.save_pretrained(root / "inpaint")
    return pipe


@functools.lru_cache(maxsize=None)
def tiny_micro_controlnet(seed: int = 5):
    """(flax module, params) of a depth ControlNet made from the micro UNet (``tiny_unet(micro=True)``)."""
    from diffusers import ControlNetModel

    from sculptjax.models.load_unet import load_controlnet

    m, _, _ = tiny_unet(micro=True)
    torch.manual_seed(seed)
    cn = ControlNetModel.from_unet(m, conditioning_embedding_out_channels=(8, 16, 16, 32))
    with torch.no_grad():
        for p in cn.parameters():
            if float(p.abs().max()) == 0.0:
                p.normal_(0.0, 0.05)
    d = tempfile.mkdtemp(prefix="tiny_micro_controlnet_")
    cn.save_pretrained(d)
    return load_controlnet(d)
