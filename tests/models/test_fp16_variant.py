"""Every loader reads fp16 weight files (``variant="fp16"``) as well as fp32 ones.

Each tiny reference model is saved in float32 and, beside it, as ``save_pretrained(variant="fp16")``
of its ``.half()`` copy (one file, or shards); a second folder holds only the fp16 files (as some
official repos ship).
Loading in fp16 must give the same bits from all three ways in: the fp32 file rounded once, the
fp16 variant named, and the fp16-only folder without a variant. Naming a variant the folder lacks
fails with a message naming it.
"""

import copy
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sculptjax.errors import MissingWeightsError


def _diffusers_unet(d):
    from tests.diffusion import tiny_sdxl as TS

    m = TS.tiny_unet(micro=True)[0]
    m.save_pretrained(d)
    return m


def _diffusers_controlnet(d):
    from tests.diffusion import tiny_sdxl as TS

    cn = TS.tiny_controlnet()[0]
    cn.save_pretrained(d)
    return cn


def _diffusers_vae(d):
    import torch
    from diffusers import AutoencoderKL

    torch.manual_seed(0)
    v = AutoencoderKL(block_out_channels=(8, 16), down_block_types=("DownEncoderBlock2D",) * 2,
                      up_block_types=("UpDecoderBlock2D",) * 2, latent_channels=4, norm_num_groups=4,
                      layers_per_block=1, sample_size=16).eval()
    v.save_pretrained(d)
    return v


def _clip_text(projection):
    def build(d):
        import torch
        from transformers import CLIPTextConfig, CLIPTextModel, CLIPTextModelWithProjection

        cfg = CLIPTextConfig(vocab_size=64, hidden_size=16, intermediate_size=32, num_hidden_layers=1,
                             num_attention_heads=2, max_position_embeddings=8, projection_dim=8, bos_token_id=0,
                             eos_token_id=1, pad_token_id=1)
        torch.manual_seed(1)
        m = (CLIPTextModelWithProjection if projection else CLIPTextModel)(cfg).eval()
        m.save_pretrained(d)
        return m

    return build


def _sam(d):
    from tests.models.sam_folder import tiny_sam_folder

    return tiny_sam_folder(d)[0]


def _metric(kind):
    def build(d):
        from tests.metrics.helpers import clip_folder, dpt_folder, vit_folder

        return {"dino": vit_folder, "clip_vision": clip_folder, "midas": dpt_folder}[kind](d, seed=4)

    return build


def _load(kind):
    """load(folder, dtype, variant) -> params, through the loader of ``kind``."""
    from sculptjax import models as M

    diffusers = {"unet": M.load_unet, "controlnet": M.load_controlnet, "vae": M.load_vae,
                 "clip_l": M.load_text_encoder, "clip_bigG": M.load_text_encoder}
    if kind in diffusers:
        return lambda d, dt, v: diffusers[kind](d, dt, variant=v)[1]
    if kind == "sam":
        return lambda d, dt, v: M.load_sam(d, dtype=dt, variant=v).params
    hf = {"dino": M.load_dino, "clip_vision": M.load_clip_vision, "midas": M.load_midas}[kind]
    return lambda d, dt, v: hf(d, dtype=dt, variant=v)[1]


BUILDERS = {"unet": _diffusers_unet, "controlnet": _diffusers_controlnet, "vae": _diffusers_vae,
            "clip_l": _clip_text(False), "clip_bigG": _clip_text(True), "sam": _sam,
            "dino": _metric("dino"), "clip_vision": _metric("clip_vision"), "midas": _metric("midas")}


def _fp16_only(both, dest):
    """A copy of folder ``both`` without its fp32 weight files."""
    shutil.copytree(both, dest)
    for f in dest.glob("*.safetensors"):
        if ".fp16." not in f.name and ".fp16-" not in f.name:
            f.unlink()
    return dest


def _rounded_to_fp16(a):
    """``a`` rounded to float16 (to nearest even) and back to its dtype, in numpy: eager jnp casts
    would compile two programs per parameter shape."""
    a = np.asarray(a)
    return a.astype(np.float16).astype(a.dtype)


def _same_bits(a, b) -> bool:
    """Two parameter trees of the same structure, dtypes and bytes."""
    if jax.tree_util.tree_structure(a) != jax.tree_util.tree_structure(b):
        return False
    return all(x.dtype == y.dtype and np.asarray(x).tobytes() == np.asarray(y).tobytes()
               for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


@pytest.mark.parametrize("kind", list(BUILDERS))
def test_fp16_variant_files_load_as_the_fp32_ones_rounded(kind, tmp_path):
    both = tmp_path / "both"
    model = BUILDERS[kind](both)
    copy.deepcopy(model).half().save_pretrained(both, variant="fp16")
    only = _fp16_only(both, tmp_path / "fp16_only")
    load = _load(kind)
    from_fp32 = load(both, "fp16", None)
    floating = {a.dtype for a in jax.tree_util.tree_leaves(from_fp32) if jnp.issubdtype(a.dtype, jnp.floating)}
    assert floating == {jnp.dtype(jnp.float16)}
    assert _same_bits(load(both, "fp16", "fp16"), from_fp32)
    assert _same_bits(load(only, "fp16", None), from_fp32)
    # the fp16 file widened to float32 is the fp32 file's weights rounded to fp16, not the originals
    wide, full = load(only, "fp32", None), load(both, "fp32", None)
    assert _same_bits(wide, jax.tree_util.tree_map(_rounded_to_fp16, full))
    assert not _same_bits(wide, full)
    with pytest.raises(MissingWeightsError, match="bf16"):
        load(both, "fp16", "bf16")


@pytest.mark.parametrize("kind", ["vae", "clip_l", "dino"])
def test_sharded_fp16_variant(kind, tmp_path):
    """Shards ``stem.fp16-0000k-of-0000n.safetensors`` listed in ``stem.safetensors.index.fp16.json``,
    as diffusers and transformers write a large fp16 variant, with the variant named or alone."""
    both = tmp_path / "both"
    model = BUILDERS[kind](both)
    copy.deepcopy(model).half().save_pretrained(both, variant="fp16", max_shard_size="4KB")
    assert list(both.glob("*.safetensors.index.fp16.json")) and len(list(both.glob("*.fp16-*.safetensors"))) > 1
    only = _fp16_only(both, tmp_path / "fp16_only")
    load = _load(kind)
    from_fp32 = load(both, "fp16", None)
    assert _same_bits(load(both, "fp16", "fp16"), from_fp32)
    assert _same_bits(load(only, "fp16", None), from_fp32)


def test_pipeline_fp16_variant(tmp_path):
    """load_pipeline(variant='fp16') reads every component's fp16 file; the VAE stays float32
    under fp16 (force_upcast), holding the fp16 file's values."""
    import importlib.util
    from pathlib import Path

    import torch

    from sculptjax.models import load_pipeline

    path = Path(__file__).resolve().parent / "test_pipeline_loader.py"
    spec = importlib.util.spec_from_file_location("_tiny_sdxl_pipeline_builder", path)
    builder = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(builder)
    root = tmp_path / "pipe"
    pipe = builder.build_tiny_sdxl(root)
    pipe.to(torch.float16).save_pretrained(root, variant="fp16")
    a, b = load_pipeline(root, "fp16"), load_pipeline(root, "fp16", variant="fp16")
    for name in ("unet", "text_encoder", "text_encoder_2"):
        assert _same_bits(getattr(a, name).params, getattr(b, name).params), name
    assert {x.dtype for x in jax.tree_util.tree_leaves(b.vae.params)} == {jnp.dtype(jnp.float32)}
    rounded = jax.tree_util.tree_map(_rounded_to_fp16, a.vae.params)
    assert _same_bits(b.vae.params, rounded)
