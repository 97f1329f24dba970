"""The blocked (head by head, query blocks) path of ``scaled_dot_product_attention`` with values
wider than the queries, as PnP's shared-weights attention gives it (Dv = streams x D)."""

import jax
import numpy as np

from sculptjax.models.attention import scaled_dot_product_attention, source_weights_attention


def _reference(q, k, v):
    q, k, v = (np.asarray(t, np.float64) for t in (q, k, v))
    logits = np.einsum("bnhd,bmhd->bhnm", q, k) / np.sqrt(q.shape[-1])
    w = np.exp(logits - logits.max(-1, keepdims=True))
    w /= w.sum(-1, keepdims=True)
    return np.einsum("bhnm,bmhe->bnhe", w, v)


def test_blocked_attention_with_wider_values_matches_softmax_attention():
    n = 2100  # logits of 2100² float32 exceed the one-block limit: the blocked path runs
    q, k, v = (jax.random.normal(jax.random.PRNGKey(i), (1, n, 1, d)) for i, d in ((0, 4), (1, 4), (2, 12)))
    out = np.asarray(scaled_dot_product_attention(q, k, v))
    assert out.shape == (1, n, 1, 12)
    np.testing.assert_allclose(out, _reference(q, k, v), rtol=2e-4, atol=2e-5)


def test_shared_source_weights_on_long_sequences():
    n, d = 2100, 4
    q, k, v = (jax.random.normal(jax.random.PRNGKey(i), (3, n, 1, d)) for i in range(3))
    out = np.asarray(source_weights_attention(q, k, v, 3, 0))
    want = np.concatenate([_reference(q[:1], k[:1], v[i:i + 1]) for i in range(3)])
    np.testing.assert_allclose(out, want, rtol=2e-4, atol=2e-5)
