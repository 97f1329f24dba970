"""Hash encoding: an independent numpy reference, exact linear reproduction, gradients."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sculptjax.errors import ConfigError
from sculptjax.nerf.hash_encoding import (HashEncodingConfig, hash_encode, hash_encoding_layout,
                                          init_hash_encoding)

SMALL = HashEncodingConfig(n_levels=4, n_features_per_level=2, log2_hashmap_size=10,
                           base_resolution=4, per_level_scale=2.0)


def _reference(table, x, cfg):
    """Per-point loop over levels and corners, written from the Instant-NGP paper (eq. 2-4)."""
    out = np.zeros((x.shape[0], cfg.n_levels * cfg.n_features_per_level))
    t_max = 2 ** cfg.log2_hashmap_size
    offset = 0
    primes = [1, 2654435761, 805459861]
    for l in range(cfg.n_levels):
        s = 2.0 ** (l * math.log2(cfg.per_level_scale)) * cfg.base_resolution - 1.0
        res = math.ceil(s) + 1
        size = min((res ** 3 + 7) // 8 * 8, t_max)
        for n, p in enumerate(x):
            pos = p * s + 0.5
            c0 = np.floor(pos).astype(np.int64)
            fr = pos - c0
            acc = np.zeros(cfg.n_features_per_level)
            for dx in (0, 1):
                for dy in (0, 1):
                    for dz in (0, 1):
                        c = c0 + np.array([dx, dy, dz])
                        if res ** 3 <= size:
                            idx = c[0] + c[1] * res + c[2] * res * res
                        else:
                            idx = ((c[0] * primes[0]) ^ (c[1] * primes[1]) ^ (c[2] * primes[2])) & 0xFFFFFFFF
                        idx %= size
                        w = (fr[0] if dx else 1 - fr[0]) * (fr[1] if dy else 1 - fr[1]) * (fr[2] if dz else 1 - fr[2])
                        acc += w * table[offset + idx]
            out[n, l * cfg.n_features_per_level:(l + 1) * cfg.n_features_per_level] = acc
        offset += size
    return out


def test_matches_reference(rng, key):
    table = np.asarray(init_hash_encoding(key, SMALL)) * 1e4   # O(1) features
    x = rng.uniform(0, 1, (37, 3)).astype(np.float32)
    layout = hash_encoding_layout(SMALL)
    assert [lv.dense for lv in layout] == [True, True, False, False]   # both kinds exercised
    got = np.asarray(hash_encode(jnp.asarray(table), jnp.asarray(x), SMALL))
    np.testing.assert_allclose(got, _reference(table.astype(np.float64), x.astype(np.float64), SMALL),
                               rtol=1e-5, atol=1e-5)


def test_default_layout_is_the_official_one():
    cfg = HashEncodingConfig()
    layout = hash_encoding_layout(cfg)
    assert cfg.n_output_dims == 32
    assert layout[0].resolution == 16 and layout[0].dense
    assert all(lv.size <= 2 ** 19 for lv in layout)
    assert abs(layout[-1].scale - 16 * 1.447269 ** 15 + 1) < 1e-6   # ~4096 finest resolution
    assert layout[-1].resolution > 4000 and not layout[-1].dense


def test_dense_level_reproduces_linear_function():
    # a dense level whose table holds f(corner) = a·corner + b interpolates f exactly (trilinear)
    cfg = HashEncodingConfig(n_levels=1, n_features_per_level=1, log2_hashmap_size=12,
                             base_resolution=8, per_level_scale=1.0)
    (lv,) = hash_encoding_layout(cfg)
    assert lv.dense
    r = lv.resolution
    ijk = np.stack(np.meshgrid(np.arange(r), np.arange(r), np.arange(r), indexing="ij"), -1).reshape(-1, 3)
    lin = ijk[:, 0] + ijk[:, 1] * r + ijk[:, 2] * r * r
    a = np.array([0.3, -0.7, 0.2])
    table = np.zeros((lv.size, 1), np.float32)
    table[lin, 0] = ijk @ a + 0.1
    x = np.random.default_rng(1).uniform(0, (r - 1.5) / lv.scale, (50, 3))  # no wrap-around.astype(np.float32)
    got = np.asarray(hash_encode(jnp.asarray(table), jnp.asarray(x), cfg))[:, 0]
    np.testing.assert_allclose(got, (x * lv.scale + 0.5) @ a + 0.1, rtol=1e-5, atol=1e-5)


def _projected(t, p, proj):
    return jnp.sum(hash_encode(t, p, SMALL) * proj)


# compiled once each, for every evaluation point of the finite differences (not op by op)
_projected_jit = jax.jit(_projected)
_projected_grads = jax.jit(jax.grad(_projected, argnums=(0, 1)))
_second_order = jax.jit(jax.grad(lambda t, p, proj: jnp.sum(jax.grad(_projected, argnums=1)(t, p, proj) ** 2)))


def test_gradients_match_finite_differences(rng, key):
    table = init_hash_encoding(key, SMALL) * 1e4
    x = jnp.asarray(rng.uniform(0.05, 0.95, (6, 3)), jnp.float32)
    proj = jnp.asarray(rng.normal(size=(6, SMALL.n_output_dims)), jnp.float32)
    f = lambda t, p: _projected_jit(t, p, proj)
    gt, gx = _projected_grads(table, x, proj)
    h = 1e-3
    for i, j in [(0, 0), (3, 2), (5, 1)]:
        e = jnp.zeros_like(x).at[i, j].set(h)
        fd = (f(table, x + e) - f(table, x - e)) / (2 * h)
        np.testing.assert_allclose(gx[i, j], fd, rtol=2e-2, atol=2e-2)
    # the encoding is linear in the table: the table gradient is exact
    d = jax.random.normal(jax.random.PRNGKey(3), table.shape)
    np.testing.assert_allclose(jnp.sum(gt * d), f(table + d, x) - f(table, x), rtol=1e-3)
    # second order w.r.t. the table through d/dx (analytic normals need it) is finite and nonzero
    g2 = _second_order(table, x, proj)
    assert np.isfinite(np.asarray(g2)).all() and float(jnp.abs(g2).max()) > 0


def test_bad_config():
    with pytest.raises(ConfigError, match="log2_hashmap_size"):
        HashEncodingConfig(log2_hashmap_size=40)


@functools.partial(jax.jit, static_argnames="lean")
def _encode_and_derivatives(table, x, proj, lean):
    """The encoding, first derivatives and second derivatives (through d/dx) of one variant, in one
    program rather than op by op."""
    f = lambda t, p: jnp.sum(jnp.sin(hash_encode(t, p, SMALL, lean=lean)) * proj)
    g1 = jax.grad(f, argnums=(0, 1))(table, x)
    g2 = jax.grad(lambda t, p: jnp.sum(jax.grad(f, argnums=1)(t, p) ** 2), argnums=(0, 1))(table, x)
    return (hash_encode(table, x, SMALL, lean=lean),) + g1 + g2


def test_lean_backward_equals_autodiff_to_second_order(rng, key):
    # the custom VJP (recompute in the backward) against plain autodiff of the same forward
    table = init_hash_encoding(key, SMALL) * 1e4
    x = jnp.asarray(rng.uniform(0, 1, (40, 3)), jnp.float32)
    proj = jnp.asarray(rng.normal(size=(40, SMALL.n_output_dims)), jnp.float32)
    got = [_encode_and_derivatives(table, x, proj, lean) for lean in (True, False)]
    for a, b in zip(*got):
        assert float(jnp.abs(b).max()) > 0
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-4 * float(jnp.abs(b).max()))


def test_lean_backward_needs_less_memory(key):
    # XLA's buffer analysis of the compiled gradient: the lean VJP stores no per-level (N, 8) arrays
    cfg = HashEncodingConfig()
    table = init_hash_encoding(key, cfg)
    x = jax.random.uniform(jax.random.PRNGKey(1), (2 ** 14, 3))
    temp = {}
    for lean in (True, False):
        g = jax.jit(jax.grad(lambda t, p: jnp.sum(hash_encode(t, p, cfg, lean=lean) ** 2)))
        m = g.lower(table, x).compile().memory_analysis()
        if m is None:
            pytest.skip("this backend reports no memory analysis")
        temp[lean] = m.temp_size_in_bytes
    per_level_saved = 2 ** 14 * 8 * (4 + 4 + 4 * cfg.n_features_per_level)   # rows, weights, features
    assert temp[False] - temp[True] > 0.5 * cfg.n_levels * per_level_saved
