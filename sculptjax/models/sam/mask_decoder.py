"""SAM's mask decoder: a two-way transformer between prompt tokens and the image embedding, then
upscaling, hypernetwork masks and an IoU head.

Notation: P prompt sets, T tokens per set (1 IoU token, K + 1 mask tokens, the sparse prompts),
g the embedding grid (64), C width (256), K multimask outputs (3).

Kirillov et al. 2023 §3 and appendix A (Fig. 14): each two-way block runs token self-attention,
token -> image cross-attention, an MLP on the tokens and image -> token cross-attention, adding
the prompt tokens' and the image's positional embeddings to queries and keys (not values);
a final token -> image attention follows. The image embedding is upscaled 4x by two transposed
2x2 convs (LN, GELU between) and the mask of token i is the dot product of its 3-layer MLP output
with every upscaled pixel. The IoU head predicts each mask's IoU. ``multimask``: masks 1..K, else
mask 0. Names mirror transformers' ``SamMaskDecoder``.
"""

from __future__ import annotations

from typing import Tuple

import flax.linen as nn
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.models.attention import scaled_dot_product_attention
from sculptjax.models.layers import Dense, Embed, LayerNorm, StoredParams, gelu_erf
from sculptjax.models.sam.config import SamMaskDecoderConfig
from sculptjax.models.vit import activation

__all__ = ["SamMaskDecoder", "ConvTranspose2x2"]


def _ln(name: str, eps: float):
    return LayerNorm(eps, dtype=None, name=name)


class ConvTranspose2x2(StoredParams, nn.Module):
    """``torch.nn.ConvTranspose2d(I, O, kernel_size=2, stride=2)``: each pixel -> a 2x2 block.

    out[2i + a, 2j + b] = x[i, j] . W[:, :, a, b] + bias. The kernel is kept as (2, 2, O, I),
    the layout the shared converter gives a torch (I, O, 2, 2) weight.
    """

    features: int

    @nn.compact
    def __call__(self, x: Float[Array, "B H W I"]) -> Float[Array, "B 2H 2W O"]:
        b, h, w, i = x.shape
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (2, 2, self.features, i))
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        y = jnp.einsum("bhwi,xyoi->bhxwyo", x, kernel) + bias
        return y.reshape(b, 2 * h, 2 * w, self.features)


class SamAttention(nn.Module):
    """Attention whose q, k, v are projected to C / downsample channels (E heads), then back to C."""

    cfg: SamMaskDecoderConfig
    downsample: int

    @nn.compact
    def __call__(self, q: Float[Array, "P N C"], k: Float[Array, "P M C"], v: Float[Array, "P M C"]):
        c = self.cfg
        inner, e = c.hidden_size // self.downsample, c.num_attention_heads
        heads = lambda t: t.reshape(t.shape[0], t.shape[1], e, inner // e)  # noqa: E731
        o = scaled_dot_product_attention(heads(Dense(inner, name="q_proj")(q)),
                                         heads(Dense(inner, name="k_proj")(k)),
                                         heads(Dense(inner, name="v_proj")(v)))
        return Dense(c.hidden_size, name="out_proj")(o.reshape(q.shape[0], q.shape[1], inner))


class _MLP(nn.Module):
    cfg: SamMaskDecoderConfig

    @nn.compact
    def __call__(self, x):
        c = self.cfg
        return Dense(c.hidden_size, name="lin2")(activation(c.hidden_act)(Dense(c.mlp_dim, name="lin1")(x)))


class SamTwoWayBlock(nn.Module):
    """One two-way block; returns the updated (tokens, image tokens)."""

    cfg: SamMaskDecoderConfig
    skip_first_layer_pe: bool

    @nn.compact
    def __call__(self, queries, keys, query_pe, key_pe):
        c = self.cfg
        eps, ds = c.layer_norm_eps, c.attention_downsample_rate
        if self.skip_first_layer_pe:
            queries = SamAttention(c, 1, name="self_attn")(queries, queries, queries)
        else:
            q = queries + query_pe
            queries = queries + SamAttention(c, 1, name="self_attn")(q, q, queries)
        queries = _ln("layer_norm1", eps)(queries)
        queries = queries + SamAttention(c, ds, name="cross_attn_token_to_image")(queries + query_pe, keys + key_pe, keys)
        queries = _ln("layer_norm2", eps)(queries)
        queries = _ln("layer_norm3", eps)(queries + _MLP(c, name="mlp")(queries))
        keys = keys + SamAttention(c, ds, name="cross_attn_image_to_token")(keys + key_pe, queries + query_pe, queries)
        return queries, _ln("layer_norm4", eps)(keys)


class _TwoWayTransformer(nn.Module):
    cfg: SamMaskDecoderConfig

    @nn.compact
    def __call__(self, tokens, image, image_pe):
        c = self.cfg
        queries, keys = tokens, image
        for i in range(c.num_hidden_layers):
            queries, keys = SamTwoWayBlock(c, i == 0, name=f"layers_{i}")(queries, keys, tokens, image_pe)
        attn = SamAttention(c, c.attention_downsample_rate, name="final_attn_token_to_image")
        queries = queries + attn(queries + tokens, keys + image_pe, keys)
        return _ln("layer_norm_final_attn", 1e-5)(queries), keys  # torch's default eps here


class _FeedForward(nn.Module):
    """proj_in -> ReLU -> (layers_i -> ReLU) x (depth - 2) -> proj_out."""

    hidden: int
    out: int
    depth: int

    @nn.compact
    def __call__(self, x):
        x = jax.nn.relu(Dense(self.hidden, name="proj_in")(x))
        for i in range(self.depth - 2):
            x = jax.nn.relu(Dense(self.hidden, name=f"layers_{i}")(x))
        return Dense(self.out, name="proj_out")(x)


class SamMaskDecoder(nn.Module):
    """(image embedding, its positional embedding, sparse and dense prompts) -> (masks, IoU).

    image (g, g, C), image_pe (g, g, C), sparse (P, S, C), dense (P or 1, g, g, C) ->
    mask logits (P, K', 4g, 4g) and predicted IoU (P, K'), K' = K with ``multimask`` else 1.
    """

    cfg: SamMaskDecoderConfig

    @nn.compact
    def __call__(self, image: Float[Array, "g g C"], image_pe: Float[Array, "g g C"],
                 sparse: Float[Array, "P S C"], dense: Float[Array, "Q g g C"],
                 multimask: bool = True) -> Tuple[Float[Array, "P K h w"], Float[Array, "P K"]]:
        c = self.cfg
        C, nm = c.hidden_size, c.num_multimask_outputs + 1
        p, g = sparse.shape[0], image.shape[0]
        out_tokens = jnp.concatenate([Embed(1, C, name="iou_token").embedding,
                                      Embed(nm, C, name="mask_tokens").embedding], axis=0)
        tokens = jnp.concatenate([jnp.broadcast_to(out_tokens, (p,) + out_tokens.shape), sparse], axis=1)
        src = jnp.broadcast_to((image[None] + dense).reshape(-1, g * g, C), (p, g * g, C))
        pos = jnp.broadcast_to(image_pe.reshape(1, g * g, C), (p, g * g, C))
        queries, keys = _TwoWayTransformer(c, name="transformer")(tokens, src, pos)
        up = ConvTranspose2x2(C // 4, name="upscale_conv1")(keys.reshape(p, g, g, C))
        up = gelu_erf(_ln("upscale_layer_norm", 1e-6)(up))
        up = gelu_erf(ConvTranspose2x2(C // 8, name="upscale_conv2")(up))
        hyper = jnp.stack([_FeedForward(C, C // 8, 3, name=f"output_hypernetworks_mlps_{i}")(queries[:, 1 + i])
                           for i in range(nm)], axis=1)
        masks = jnp.einsum("ptc,phwc->pthw", hyper, up)
        iou = _FeedForward(c.iou_head_hidden_dim, nm, c.iou_head_depth, name="iou_prediction_head")(queries[:, 0])
        sl = slice(1, None) if multimask else slice(0, 1)
        return masks[:, sl], iou[:, sl]
