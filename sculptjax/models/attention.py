"""diffusers ``Attention`` (the default ``AttnProcessor2_0`` path): multi-head scaled dot-product
attention with ``to_q``, ``to_k``, ``to_v``, ``to_out.0``.

Notation: x (B, N, Cq) queries' input, c (B, M, Cc) context (x itself for self-attention),
q = x W_q, k = c W_k, v = c W_v (each B, N|M, h d), out = softmax(q k^T / sqrt(d)) v W_o.
The query/key of self-attention are PnP injection sites (see ``injection.py``).
"""

from __future__ import annotations

from typing import Dict, Optional, Tuple

import flax.linen as nn
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.models.injection import Injection, inject_site

__all__ = ["Attention", "scaled_dot_product_attention"]


_BLOCK_BYTES = 8 * 2 ** 20  # target size of one query block's logits (cache-sized; see below)


def _full_attention(q, k, v):
    scale = jnp.float32(q.shape[-1] ** -0.5)
    logits = jnp.einsum("bhnd,bhmd->bhnm", q, k, preferred_element_type=jnp.float32) * scale
    w = jax.nn.softmax(logits, axis=-1).astype(v.dtype)
    return jnp.einsum("bhnm,bhmd->bhnd", w, v)


def _query_block(B: int, H: int, N: int, M: int) -> int:
    """Largest power-of-two divisor of N whose (B, H, bq, M) float32 logits fit in _BLOCK_BYTES."""
    bq = N
    while bq % 2 == 0 and bq > 16 and B * H * bq * M * 4 > _BLOCK_BYTES:
        bq //= 2
    return bq


def scaled_dot_product_attention(q: Float[Array, "B N H D"], k: Float[Array, "B M H D"],
                                 v: Float[Array, "B M H D"]) -> Float[Array, "B N H D"]:
    """softmax(q k^T / sqrt(D)) v per head; logits and softmax in float32.

    Long sequences are processed in query blocks (``lax.map``) so that one block's logits stay
    cache-sized: on CPU this is 2-3x faster than materialising the (B, H, N, M) logits and needs
    N / bq times less memory; the result is the same up to float rounding.
    """
    B, N, H, D = q.shape
    M = k.shape[1]
    qh, kh, vh = (jnp.transpose(t, (0, 2, 1, 3)) for t in (q, k, v))
    bq = _query_block(B, H, N, M)
    if bq == N:
        o = _full_attention(qh, kh, vh)
    else:
        qb = jnp.moveaxis(qh.reshape(B, H, N // bq, bq, D), 2, 0)
        o = jax.lax.map(lambda qq: _full_attention(qq, kh, vh), qb)  # (N/bq, B, H, bq, D)
        o = jnp.moveaxis(o, 0, 2).reshape(B, H, N, D)
    return jnp.transpose(o, (0, 2, 1, 3))


class Attention(nn.Module):
    """Multi-head attention with diffusers' parameter names. (B, N, C) -> (B, N, query_dim)."""

    query_dim: int
    heads: int
    dim_head: int
    bias: bool = False
    out_bias: bool = True
    site: str = ""  # diffusers name of this module, for injection
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: Float[Array, "B N C"], context: Optional[Float[Array, "B M D"]] = None,
                 inj: Optional[Injection] = None) -> Tuple[Float[Array, "B N C"], Dict[str, Array]]:
        inner = self.heads * self.dim_head
        ctx = x if context is None else context
        q = nn.Dense(inner, use_bias=self.bias, dtype=self.dtype, name="to_q")(x)
        k = nn.Dense(inner, use_bias=self.bias, dtype=self.dtype, name="to_k")(ctx)
        v = nn.Dense(inner, use_bias=self.bias, dtype=self.dtype, name="to_v")(ctx)
        captured: Dict[str, Array] = {}
        if context is None:
            q, cq = inject_site(inj, self.site, q, "attentions", self.site + ".to_q")
            k, ck = inject_site(inj, self.site, k, "attentions", self.site + ".to_k")
            captured = {**cq, **ck}
        B, N, _ = q.shape
        M = k.shape[1]
        o = scaled_dot_product_attention(q.reshape(B, N, self.heads, self.dim_head),
                                         k.reshape(B, M, self.heads, self.dim_head),
                                         v.reshape(B, M, self.heads, self.dim_head))
        o = nn.Dense(self.query_dim, use_bias=self.out_bias, dtype=self.dtype, name="to_out_0")(o.reshape(B, N, inner))
        return o, captured
