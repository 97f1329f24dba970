"""Timestep embeddings (diffusers ``Timesteps``, ``TimestepEmbedding``), used for the diffusion
step t and for SDXL's ``text_time`` added conditioning (``time_ids``: original size, crop corner,
target size — SDXL paper, Sec. 2.2).

Notation: t (B,) timesteps, possibly fractional; d the embedding width; half = d // 2;
freq_k = exp(-ln(max_period) * k / (half - shift)), emb = [sin(t freq), cos(t freq)]
(DDPM / Transformer sinusoidal embedding), swapped to [cos, sin] when ``flip_sin_to_cos``.
"""

from __future__ import annotations

import math

import flax.linen as nn
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.models.layers import Dense, activation

__all__ = ["timestep_embedding", "TimestepEmbedding"]


def timestep_embedding(t: Float[Array, "B"], dim: int, *, flip_sin_to_cos: bool = False,
                       downscale_freq_shift: float = 1.0, scale: float = 1.0,
                       max_period: int = 10000) -> Float[Array, "B dim"]:
    """diffusers ``get_timestep_embedding``, in float32."""
    half = dim // 2
    exponent = -math.log(max_period) * jnp.arange(half, dtype=jnp.float32)
    exponent = exponent / jnp.float32(half - downscale_freq_shift)
    freqs = jnp.exp(exponent)
    emb = jnp.asarray(t, jnp.float32)[:, None] * freqs[None, :]
    emb = jnp.float32(scale) * emb
    emb = jnp.concatenate([jnp.sin(emb), jnp.cos(emb)], axis=-1)
    if flip_sin_to_cos:
        emb = jnp.concatenate([emb[:, half:], emb[:, :half]], axis=-1)
    if dim % 2 == 1:
        emb = jnp.pad(emb, ((0, 0), (0, 1)))
    return emb


class TimestepEmbedding(nn.Module):
    """``linear_1 -> act -> linear_2`` (diffusers ``TimestepEmbedding``). (B, in) -> (B, out)."""

    features: int
    act_fn: str = "silu"
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: Float[Array, "B C"]) -> Float[Array, "B F"]:
        x = Dense(self.features, dtype=self.dtype, name="linear_1")(x.astype(self.dtype))
        x = activation(self.act_fn)(x)
        return Dense(self.features, dtype=self.dtype, name="linear_2")(x)
