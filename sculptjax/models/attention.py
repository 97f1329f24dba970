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
import numpy as np
from jaxtyping import Array, Float

from sculptjax.errors import ConfigError
from sculptjax.models.injection import Injection, inject_site, shared_source_gate
from sculptjax.models.layers import Dense

__all__ = ["Attention", "scaled_dot_product_attention", "source_weights_attention"]


_BLOCK_BYTES = 16 * 2 ** 20  # largest logits block of one head (see scaled_dot_product_attention)


def _softmax_product(logits: Float[Array, "... N M"], v: Float[Array, "... M Dv"]) -> Float[Array, "... N Dv"]:
    """softmax(logits) v, normalised after the product: (e v) / sum(e) with e = exp(logits - max).

    The same numbers as normalising the weights first, but the division runs over N x Dv values
    instead of N x M, and XLA:CPU keeps the product in one fast kernel (faster than
    ``jax.nn.softmax`` first).
    The max only shifts the exponent (softmax is shift-invariant), so no gradient flows through it.
    """
    e = jnp.exp(logits - jax.lax.stop_gradient(jnp.max(logits, axis=-1, keepdims=True)))
    o = jnp.matmul(e.astype(v.dtype), v, preferred_element_type=jnp.float32)
    return (o / jnp.sum(e, axis=-1, keepdims=True)).astype(v.dtype)


def _add_rel_pos(logits: Float[Array, "... N M"], rel_pos) -> Float[Array, "... N M"]:
    """logits + rel_h[..., n, i] + rel_w[..., n, j] at key m = i * Kw + j (None: logits unchanged)."""
    if rel_pos is None:
        return logits
    rh, rw = (r.astype(logits.dtype) for r in rel_pos)  # the bias joins the float32 logits
    grid = logits.shape[:-1] + (rh.shape[-1], rw.shape[-1])
    return (logits.reshape(grid) + rh[..., :, None] + rw[..., None, :]).reshape(logits.shape)


def _full_attention(q, k, v, rel_pos=None):
    scale = np.float32(q.shape[-1] ** -0.5)
    # einsum "bhnd,bhmd->bhnm" as the dot_general it lowers to, without its per-call path search
    logits = jax.lax.dot_general(q, k, (((3,), (3,)), ((0, 1), (0, 1))), preferred_element_type=jnp.float32) * scale
    return _softmax_product(_add_rel_pos(logits, rel_pos), v)


def _query_block(N: int, M: int) -> int:
    """Largest power-of-two divisor of N whose (bq, M) float32 logits fit in _BLOCK_BYTES."""
    bq = N
    while bq % 2 == 0 and bq > 16 and bq * M * 4 > _BLOCK_BYTES:
        bq //= 2
    return bq


def _head_attention(q: Float[Array, "N D"], kt: Float[Array, "D M"], v: Float[Array, "M Dv"], bq: int,
                    rel_pos=None):
    """One head, queries in blocks of bq: plain 2D matrix products and a row softmax per block.

    rel_pos: None or (rel_h (N, Kh), rel_w (N, Kw)), blocked along the queries with them.
    """
    def block(a):
        qb, rb = a
        return _softmax_product(_add_rel_pos(jnp.dot(qb, kt, preferred_element_type=jnp.float32), rb), v)

    if bq == q.shape[0]:
        return block((q, rel_pos))
    split = lambda t: t.reshape((-1, bq) + t.shape[1:])  # noqa: E731
    rb = None if rel_pos is None else tuple(split(r) for r in rel_pos)
    return jax.lax.map(block, (split(q), rb)).reshape(q.shape[0], v.shape[-1])


def scaled_dot_product_attention(q: Float[Array, "B N H D"], k: Float[Array, "B M H D"],
                                 v: Float[Array, "B M H Dv"], rel_pos=None) -> Float[Array, "B N H Dv"]:
    """softmax(q k^T / sqrt(D) + bias) v per head; logits and softmax in float32.

    rel_pos: None (bias 0) or a decomposed relative-position bias ``(rel_h (B, N, H, Kh),
    rel_w (B, N, H, Kw))`` over keys on a Kh x Kw grid (M = Kh Kw, row-major): bias[n, i Kw + j]
    = rel_h[n, i] + rel_w[n, j] (MViTv2, Li et al. 2022, eq. 4; SAM's image encoder). The bias is
    formed block by block, never as a whole (B, H, N, M) array.

    When all logits fit in _BLOCK_BYTES they are one batched product. Longer sequences go head
    by head (``lax.map``) and, within a head, in query blocks whose logits fit in _BLOCK_BYTES:
    XLA:CPU's batched matrix products over (batch, head) run at a third of its 2D GEMM speed,
    and the (B, H, N, M) logits would not stay in cache. Head by head is faster than batched
    query blocks at SDXL's self-attention sizes and needs N / bq times less memory than the whole
    logits; the result is the same up to float rounding.
    """
    B, N, H, D = q.shape
    M = k.shape[1]
    if B * H * N * M * 4 <= _BLOCK_BYTES:
        qh, kh, vh = (jnp.transpose(t, (0, 2, 1, 3)) for t in (q, k, v))
        rh = None if rel_pos is None else tuple(jnp.transpose(r, (0, 2, 1, 3)) for r in rel_pos)
        return jnp.transpose(_full_attention(qh, kh, vh, rh), (0, 2, 1, 3))
    scale = jnp.asarray(D ** -0.5, q.dtype)
    qh = jnp.transpose(q * scale, (0, 2, 1, 3)).reshape(B * H, N, D)
    kt = jnp.transpose(k, (0, 2, 3, 1)).reshape(B * H, D, M)
    vh = jnp.transpose(v, (0, 2, 1, 3)).reshape(B * H, M, v.shape[-1])  # Dv may differ from D
    rh = None if rel_pos is None else tuple(
        jnp.transpose(r, (0, 2, 1, 3)).reshape(B * H, N, r.shape[-1]) for r in rel_pos)
    bq = _query_block(N, M)
    o = jax.lax.map(lambda a: _head_attention(*a[:3], bq, a[3]), (qh, kt, vh, rh))
    return jnp.transpose(o.reshape(B, H, N, -1), (0, 2, 1, 3))


def source_weights_attention(q: Float[Array, "B N H D"], k: Float[Array, "B M H D"], v: Float[Array, "B M H D"],
                             n_streams: int, source: int) -> Float[Array, "B N H D"]:
    """Attention of n_streams batch chunks that all use the query and key of chunk ``source``.

    This is what PnP's self-attention injection computes for the target streams (their q, k are
    overwritten by the source's): the attention weights softmax(q_s k_s^T / sqrt(D)) are the same
    for every stream, so they are computed once and applied to all streams' values at once
    (values side by side per head), instead of n_streams times.
    """
    B, N, H, D = q.shape
    M, b = k.shape[1], B // n_streams
    qs, ks = q[source * b:(source + 1) * b], k[source * b:(source + 1) * b]
    vs = jnp.transpose(v.reshape(n_streams, b, M, H, D), (1, 2, 3, 0, 4)).reshape(b, M, H, n_streams * D)
    o = scaled_dot_product_attention(qs, ks, vs).reshape(b, N, H, n_streams, D)
    return jnp.transpose(o, (3, 0, 1, 2, 4)).reshape(B, N, H, D)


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
        q = Dense(inner, use_bias=self.bias, dtype=self.dtype, name="to_q")(x)
        k = Dense(inner, use_bias=self.bias, dtype=self.dtype, name="to_k")(ctx)
        v = Dense(inner, use_bias=self.bias, dtype=self.dtype, name="to_v")(ctx)
        captured: Dict[str, Array] = {}
        B, N, _ = q.shape
        heads = lambda t: t.reshape(t.shape[0], t.shape[1], self.heads, self.dim_head)  # noqa: E731
        gate = shared_source_gate(inj, self.site, "attentions") if context is None else None
        if gate is not None:
            # injection on: every stream attends with the source's weights, computed once;
            # off: plain attention. A real branch under lax.scan (under vmap, both run).
            plan = inj.plan
            if B % plan.n_streams:
                raise ConfigError(f"injection: batch {B} is not a multiple of n_streams={plan.n_streams}")
            o = jax.lax.cond(
                gate, lambda q, k, v: source_weights_attention(q, k, v, plan.n_streams, plan.source),
                scaled_dot_product_attention, heads(q), heads(k), heads(v))
        else:
            if context is None:
                q, cq = inject_site(inj, self.site, q, "attentions", self.site + ".to_q")
                k, ck = inject_site(inj, self.site, k, "attentions", self.site + ".to_k")
                captured = {**cq, **ck}
            o = scaled_dot_product_attention(heads(q), heads(k), heads(v))
        o = Dense(self.query_dim, use_bias=self.out_bias, dtype=self.dtype, name="to_out_0")(o.reshape(B, N, inner))
        return o, captured
