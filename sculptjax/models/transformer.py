"""diffusers ``Transformer2DModel`` (continuous input) and ``BasicTransformerBlock``.

Transformer2D: GroupNorm(eps 1e-6) -> proj_in (1x1 conv, or linear when ``use_linear_projection``)
-> L BasicTransformerBlocks over the H*W tokens -> proj_out -> + residual.
BasicTransformerBlock: x += attn1(LN1 x); x += attn2(LN2 x, context); x += FF(LN3 x), with FF the
GEGLU feed-forward: (a, g) = split(x W1); (a * gelu(g)) W2 (exact GELU, as torch).
"""

from __future__ import annotations

from typing import Dict, Optional, Tuple

import flax.linen as nn
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.models.attention import Attention
from sculptjax.models.injection import Injection
from sculptjax.models.layers import Dense, GroupNorm, LayerNorm, conv2d, gelu_erf

__all__ = ["GEGLUFeedForward", "BasicTransformerBlock", "Transformer2D"]


class GEGLUFeedForward(nn.Module):
    """diffusers ``FeedForward(activation_fn='geglu')``: ``net.0.proj`` then ``net.2``."""

    dim: int
    mult: int = 4
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: Float[Array, "B N C"]) -> Float[Array, "B N C"]:
        inner = self.dim * self.mult
        h = _GEGLU(inner, self.dtype, name="net_0")(x)
        return Dense(self.dim, dtype=self.dtype, name="net_2")(h)


class _GEGLU(nn.Module):
    inner: int
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x):
        a, g = jnp.split(Dense(self.inner * 2, dtype=self.dtype, name="proj")(x), 2, axis=-1)
        return a * gelu_erf(g)


class BasicTransformerBlock(nn.Module):
    """(B, N, C), context (B, M, D) -> (B, N, C), captured (attn1 query/key when planned)."""

    dim: int
    heads: int
    dim_head: int
    only_cross_attention: bool = False
    site: str = ""
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x, context, inj: Optional[Injection] = None):
        ln = lambda name: LayerNorm(1e-5, dtype=self.dtype, name=name)  # noqa: E731
        attn = lambda name: Attention(self.dim, self.heads, self.dim_head, site=f"{self.site}.{name}",  # noqa: E731
                                      dtype=self.dtype, name=name)
        h, cap = attn("attn1")(ln("norm1")(x), context if self.only_cross_attention else None, inj)
        x = x + h
        h, _ = attn("attn2")(ln("norm2")(x), context, None)
        x = x + h
        x = x + GEGLUFeedForward(self.dim, dtype=self.dtype, name="ff")(ln("norm3")(x))
        return x, cap


class Transformer2D(nn.Module):
    """(B, H, W, C), context (B, M, D) -> (B, H, W, C), captured dict."""

    heads: int
    dim_head: int
    num_layers: int = 1
    groups: int = 32
    use_linear_projection: bool = False
    only_cross_attention: bool = False
    site: str = ""
    remat: bool = False
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: Float[Array, "B H W C"], context: Float[Array, "B M D"],
                 inj: Optional[Injection] = None) -> Tuple[Float[Array, "B H W C"], Dict[str, Array]]:
        B, H, W, C = x.shape
        inner = self.heads * self.dim_head
        residual = x
        h = GroupNorm(self.groups, 1e-6, self.dtype, name="norm")(x)
        if self.use_linear_projection:
            h = Dense(inner, dtype=self.dtype, name="proj_in")(h.reshape(B, H * W, C))
        else:
            h = conv2d(inner, 1, dtype=self.dtype, name="proj_in")(h).reshape(B, H * W, inner)
        block_cls = nn.remat(BasicTransformerBlock) if self.remat else BasicTransformerBlock
        captured: Dict[str, Array] = {}
        for i in range(self.num_layers):
            h, cap = block_cls(inner, self.heads, self.dim_head, self.only_cross_attention,
                               site=f"{self.site}.transformer_blocks.{i}", dtype=self.dtype,
                               name=f"transformer_blocks_{i}")(h, context, inj)
            captured.update(cap)
        if self.use_linear_projection:
            h = Dense(C, dtype=self.dtype, name="proj_out")(h).reshape(B, H, W, C)
        else:
            h = conv2d(C, 1, dtype=self.dtype, name="proj_out")(h.reshape(B, H, W, inner))
        return h + residual, captured
