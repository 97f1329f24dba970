"""scaled_dot_product_attention: its head-by-head, query-blocked path equals torch's SDPA."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

import sculptjax.models.attention as attn


@pytest.mark.parametrize("n, m", [(64, 64), (256, 48), (48, 16)])
def test_blocked_path_matches_torch_sdpa(monkeypatch, n, m):
    # A small block budget forces the per-head path with several query blocks at test sizes.
    monkeypatch.setattr(attn, "_BLOCK_BYTES", 16 * m * 4)
    B, H, D = 2, 3, 8
    assert B * H * n * m * 4 > attn._BLOCK_BYTES  # not the batched path
    assert attn._query_block(n, m) < n  # several query blocks per head
    rng = np.random.default_rng(0)
    q = rng.standard_normal((B, n, H, D)).astype(np.float32) * 2
    k, v = (rng.standard_normal((B, m, H, D)).astype(np.float32) for _ in range(2))
    ours = np.asarray(jax.jit(attn.scaled_dot_product_attention)(q, k, v))
    t = lambda a: torch.from_numpy(a.transpose(0, 2, 1, 3).copy())
    ref = torch.nn.functional.scaled_dot_product_attention(t(q), t(k), t(v)).numpy().transpose(0, 2, 1, 3)
    np.testing.assert_allclose(ours, ref, rtol=1e-5, atol=1e-5)


def test_blocked_and_batched_paths_agree_in_value_and_gradient(monkeypatch):
    rng = np.random.default_rng(1)
    q, k, v = (jnp.asarray(rng.standard_normal((1, 64, 2, 8)), jnp.float32) for _ in range(3))
    loss = lambda q, k, v: jnp.sum(jnp.sin(attn.scaled_dot_product_attention(q, k, v)))
    # two jitted functions: each traces its own path, under the block budget in force when called
    batched = jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2)))(q, k, v)
    monkeypatch.setattr(attn, "_BLOCK_BYTES", 16 * 64 * 4)  # per head, blocks of 16 queries
    blocked = jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2)))(q, k, v)
    np.testing.assert_allclose(blocked[0], batched[0], rtol=1e-5)
    for a, b in zip(blocked[1], batched[1]):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
