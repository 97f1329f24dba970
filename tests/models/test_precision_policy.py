"""The float32 islands of the numerics policy, read off the traced programs of reduced-precision networks.

In a bf16 / fp16 network the matrix products and convolutions run in that dtype, while every
exponential (the attention softmax), every sine and cosine (the timestep embedding) and every
sum and max (normalisation statistics, the softmax's row sums and shifts) runs in float32, and
the attention logits QK^T are reduced-precision products accumulated into float32
(docs/precision.md). The jaxpr of each network, sub-programs included, must show all three.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tests.diffusion import tiny_sdxl as TS

FLOAT32_PRIMITIVES = ("exp", "sin", "cos", "reduce_sum", "reduce_max")
LOW_PRIMITIVES = ("dot_general", "conv_general_dilated")


def _eqns(jaxpr):
    """Every equation of ``jaxpr`` and of the programs nested in it (jit, remat, scan, custom rules)."""
    for eqn in jaxpr.eqns:
        yield eqn
        for v in eqn.params.values():
            for sub in (v if isinstance(v, (list, tuple)) else [v]):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    yield from _eqns(inner)


def _floating(vs):
    return {str(v.aval.dtype) for v in vs
            if hasattr(getattr(v, "aval", None), "dtype") and jnp.issubdtype(v.aval.dtype, jnp.floating)}


def _dtypes_by_primitive(fn, *args):
    """{primitive name: floating operand dtypes}, and under "dot_general->" the (operands, result)
    dtype pairs of the matrix products."""
    out = {"dot_general->": set()}
    for eqn in _eqns(jax.make_jaxpr(fn)(*args).jaxpr):
        out.setdefault(eqn.primitive.name, set()).update(_floating(eqn.invars))
        if eqn.primitive.name == "dot_general":
            out["dot_general->"].add((tuple(sorted(_floating(eqn.invars))), tuple(_floating(eqn.outvars))))
    return out


def _unet(dtype):
    from sculptjax.models.load_unet import load_unet

    module, params = load_unet(TS.tiny_unet(micro=True)[1], dtype)
    rng = np.random.default_rng(0)
    x, ctx = jnp.asarray(rng.standard_normal((1, 8, 8, 4)), jnp.float32), jnp.ones((1, TS.L, TS.D), jnp.float32)
    added = {"text_embeds": jnp.ones((1, TS.P)), "time_ids": jnp.ones((1, 6))}
    return lambda p: module.apply({"params": p}, x, 641.0, ctx, added_cond=added), params


def _vae_decode(dtype):
    import tempfile

    import torch
    from diffusers import AutoencoderKL

    from sculptjax.models.vae import load_vae, vae_decode

    torch.manual_seed(0)
    d = tempfile.mkdtemp(prefix="policy_vae_")
    AutoencoderKL(block_out_channels=(8, 16), down_block_types=("DownEncoderBlock2D",) * 2,
                  up_block_types=("UpDecoderBlock2D",) * 2, latent_channels=4, norm_num_groups=4,
                  layers_per_block=1, sample_size=16).save_pretrained(d)
    module, params = load_vae(d, dtype)
    return lambda p: vae_decode(module, p, jnp.ones((1, 4, 4, 4), jnp.float32)), params


def _clip_text(dtype):
    import tempfile

    import torch
    from transformers import CLIPTextConfig, CLIPTextModelWithProjection

    from sculptjax.models.clip_text import clip_text_forward, load_text_encoder

    torch.manual_seed(0)
    cfg = CLIPTextConfig(vocab_size=64, hidden_size=16, intermediate_size=32, num_hidden_layers=1,
                         num_attention_heads=2, max_position_embeddings=8, projection_dim=8, bos_token_id=0,
                         eos_token_id=1, pad_token_id=1)
    d = tempfile.mkdtemp(prefix="policy_clip_")
    CLIPTextModelWithProjection(cfg).save_pretrained(d)
    module, params = load_text_encoder(d, dtype)
    return lambda p: clip_text_forward(module, p, jnp.arange(8, dtype=jnp.int32)[None]).last_hidden_state, params


NETWORKS = {"unet": _unet, "vae_decode": _vae_decode, "clip_text": _clip_text}


@pytest.mark.parametrize("dtype", ["bf16", "fp16"])
@pytest.mark.parametrize("network", list(NETWORKS))
def test_statistics_and_softmax_in_float32_products_in_the_precision(network, dtype):
    fn, params = NETWORKS[network](dtype)
    low = str(jnp.dtype({"bf16": jnp.bfloat16, "fp16": jnp.float16}[dtype]))
    seen = _dtypes_by_primitive(fn, params)
    islands = {p: seen[p] for p in FLOAT32_PRIMITIVES if p in seen}
    assert "reduce_sum" in islands and "exp" in islands  # the network has statistics and a softmax
    assert all(d == {"float32"} for d in islands.values()), islands
    products = set().union(*(seen.get(p, set()) for p in LOW_PRIMITIVES))
    assert low in products, products  # the matrix products really run in the reduced dtype
    assert ((low,), ("float32",)) in seen["dot_general->"], seen["dot_general->"]  # QK^T into float32
