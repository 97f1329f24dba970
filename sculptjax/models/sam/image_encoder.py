"""SAM's image encoder: a ViT with windowed and global attention, decomposed relative positions, a neck.

Notation: S input side (1024), P patch size (16), g = S / P the patch grid (64), D hidden size,
E heads, Dh = D / E, w the attention window (14; 0 = global), C output channels (256).

Kirillov et al. 2023 (Segment Anything) §3 and appendix A: an MAE ViT (Li et al. 2022, ViTDet)
whose blocks attend inside non-overlapping w x w windows (the grid zero-padded to a multiple of w)
except a few global blocks; every attention adds MViTv2's decomposed relative position bias
(Li et al. 2022, eq. 4): logits[(y, x), (y', x')] += q_(y,x) . R^h[y - y'] + q_(y,x) . R^w[x - x'].
The neck is conv1x1 -> LN -> conv3x3 -> LN to C channels. Arrays are NHWC; the module tree
mirrors transformers' ``SamVisionEncoder`` names (``layers.0.attn.qkv``, ``neck.conv1``).
"""

from __future__ import annotations

from typing import Tuple

import flax.linen as nn
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from sculptjax.models.attention import scaled_dot_product_attention
from sculptjax.models.layers import Conv, Dense, LayerNorm, StoredParams, conv2d
from sculptjax.models.sam.config import SamVisionConfig
from sculptjax.models.vit import activation, resize_matrix

__all__ = ["SamVisionEncoder", "relative_position_table", "window_partition", "window_unpartition"]


def relative_position_table(rel_pos: Float[Array, "L Dh"], q_size: int, k_size: int) -> Float[Array, "q k Dh"]:
    """R[i, j] = the (linearly resampled) table row of the offset i - j between query i and key j.

    As transformers' ``get_rel_pos``: the (L, Dh) table is resampled to 2 max(q, k) - 1 rows
    (torch ``F.interpolate(mode='linear')``, identity when L already fits) and the offsets of
    grids of different sizes are scaled to the longer one.
    """
    n = 2 * max(q_size, k_size) - 1
    if rel_pos.shape[0] != n:
        m = jnp.asarray(resize_matrix(rel_pos.shape[0], n, "bilinear", align_corners=False), rel_pos.dtype)
        rel_pos = jnp.dot(m, rel_pos)
    qc = np.arange(q_size)[:, None] * max(k_size / q_size, 1.0)
    kc = np.arange(k_size)[None, :] * max(q_size / k_size, 1.0)
    idx = ((qc - kc) + (k_size - 1) * max(q_size / k_size, 1.0)).astype(np.int64)
    return rel_pos[jnp.asarray(idx, jnp.int32)]


def window_partition(x: Float[Array, "B H W D"], w: int) -> Tuple[Float[Array, "Bn w w D"], Tuple[int, int]]:
    """Zero-pad H, W up to multiples of w and cut into (B * H'/w * W'/w) windows, row-major."""
    b, h, wd, d = x.shape
    ph, pw = (-h) % w, (-wd) % w
    x = jnp.pad(x, ((0, 0), (0, ph), (0, pw), (0, 0)))
    hp, wp = h + ph, wd + pw
    x = x.reshape(b, hp // w, w, wp // w, w, d).transpose(0, 1, 3, 2, 4, 5)
    return x.reshape(-1, w, w, d), (hp, wp)


def window_unpartition(x: Float[Array, "Bn w w D"], w: int, padded: Tuple[int, int],
                       size: Tuple[int, int]) -> Float[Array, "B H W D"]:
    """Inverse of :func:`window_partition`, cropping the padding away."""
    hp, wp = padded
    b = x.shape[0] // ((hp // w) * (wp // w))
    x = x.reshape(b, hp // w, wp // w, w, w, -1).transpose(0, 1, 3, 2, 4, 5).reshape(b, hp, wp, -1)
    return x[:, :size[0], :size[1]]


class SamVisionAttention(StoredParams, nn.Module):
    """Multi-head self-attention over an (h, w) grid with a decomposed relative position bias."""

    cfg: SamVisionConfig
    window: int  # 0: global (the table covers the whole grid)

    @nn.compact
    def __call__(self, x: Float[Array, "B h w D"]) -> Float[Array, "B h w D"]:
        c = self.cfg
        b, h, w, d = x.shape
        e = c.num_attention_heads
        dh = d // e
        qkv = Dense(3 * d, use_bias=c.qkv_bias, name="qkv")(x).reshape(b, h * w, 3, e, dh)
        q, k, v = qkv[:, :, 0], qkv[:, :, 1], qkv[:, :, 2]
        rel = None
        if c.use_rel_pos:
            side = self.window if self.window > 0 else c.grid
            rph = self.param("rel_pos_h", nn.initializers.zeros, (2 * side - 1, dh))
            rpw = self.param("rel_pos_w", nn.initializers.zeros, (2 * side - 1, dh))
            qg = q.reshape(b, h, w, e, dh)
            rel_h = jnp.einsum("byxec,ykc->byxek", qg, relative_position_table(rph, h, h)).reshape(b, h * w, e, h)
            rel_w = jnp.einsum("byxec,xkc->byxek", qg, relative_position_table(rpw, w, w)).reshape(b, h * w, e, w)
            rel = (rel_h, rel_w)
        o = scaled_dot_product_attention(q, k, v, rel).reshape(b, h, w, d)
        return Dense(d, name="proj")(o)


class _MLP(nn.Module):
    hidden: int
    out: int
    act: str

    @nn.compact
    def __call__(self, x):
        return Dense(self.out, name="lin2")(activation(self.act)(Dense(self.hidden, name="lin1")(x)))


class SamVisionLayer(nn.Module):
    """x + Attn(LN x) (windowed unless global), then + MLP(LN x)."""

    cfg: SamVisionConfig
    window: int

    @nn.compact
    def __call__(self, x: Float[Array, "B g g D"]) -> Float[Array, "B g g D"]:
        c = self.cfg
        h = LayerNorm(c.layer_norm_eps, dtype=None, name="layer_norm1")(x)
        attn = SamVisionAttention(c, self.window, name="attn")
        if self.window > 0:
            win, padded = window_partition(h, self.window)
            h = window_unpartition(attn(win), self.window, padded, x.shape[1:3])
        else:
            h = attn(h)
        x = x + h
        h = LayerNorm(c.layer_norm_eps, dtype=None, name="layer_norm2")(x)
        return x + _MLP(c.mlp_hidden, c.hidden_size, c.hidden_act, name="mlp")(h)


class _Neck(nn.Module):
    cfg: SamVisionConfig

    @nn.compact
    def __call__(self, x):
        oc = self.cfg.output_channels
        x = conv2d(oc, 1, use_bias=False, dtype=x.dtype, name="conv1")(x)
        x = LayerNorm(1e-6, dtype=None, name="layer_norm1")(x)
        x = conv2d(oc, 3, use_bias=False, dtype=x.dtype, name="conv2")(x)
        return LayerNorm(1e-6, dtype=None, name="layer_norm2")(x)


class _PatchEmbed(nn.Module):
    cfg: SamVisionConfig

    @nn.compact
    def __call__(self, pixels):
        p = self.cfg.patch_size
        return Conv(self.cfg.hidden_size, (p, p), strides=(p, p), padding="VALID", name="projection")(pixels)


class SamVisionEncoder(StoredParams, nn.Module):
    """transformers ``SamVisionEncoder``: normalised, padded pixels (B, S, S, 3) -> (B, g, g, C)."""

    cfg: SamVisionConfig

    @nn.compact
    def __call__(self, pixels: Float[Array, "B S S 3"]) -> Float[Array, "B g g C"]:
        c = self.cfg
        x = _PatchEmbed(c, name="patch_embed")(pixels)
        if c.use_abs_pos:
            pos = self.param("pos_embed", nn.initializers.zeros, (1, c.grid, c.grid, c.hidden_size))
            x = x + pos.astype(x.dtype)
        for i in range(c.num_hidden_layers):
            x = SamVisionLayer(c, c.window(i), name=f"layers_{i}")(x)
        return _Neck(c, name="neck")(x)
