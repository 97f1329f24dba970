"""Prefix counts of boolean masks as small matrix products (the level lists and compaction).

``jnp.cumsum`` is a slow reduce-window scan on XLA:CPU, and the rasterizer needs one per level
and one for compaction. Within blocks of B = 64 elements the
inclusive counts are one product with the B x B upper-triangular matrix of ones (exact: float32
holds sums of up to 2^24 ones), and only the N / B block totals take a ``cumsum``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Int

__all__ = ["prefix_counts"]

BLOCK = 64


def prefix_counts(masks: Bool[Array, "L N"]) -> Int[Array, "L N"]:
    """Inclusive prefix counts along N of L masks at once: out[l, n] = sum(masks[l, :n + 1])."""
    L, N = masks.shape
    n = -(-N // BLOCK) * BLOCK
    m = jnp.pad(masks, ((0, 0), (0, n - N))).astype(jnp.float32).reshape(L * (n // BLOCK), BLOCK)
    upper = jnp.triu(jnp.ones((BLOCK, BLOCK), jnp.float32))  # upper[i, j] = 1 where i <= j
    within = jnp.matmul(m, upper, precision=jax.lax.Precision.HIGHEST).astype(jnp.int32)
    within = within.reshape(L, n // BLOCK, BLOCK)
    totals = within[:, :, -1]
    before = jnp.cumsum(totals, axis=1, dtype=jnp.int32) - totals
    return (within + before[:, :, None]).reshape(L, n)[:, :N]
