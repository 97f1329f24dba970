"""Shared layers against torch: the exact GELU and the GroupNorm every network here uses; how their
parameters are read back and templated."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch
from flax import errors as flax_errors

from sculptjax.models.layers import Conv, Dense, Embed, LayerNorm, StoredParams, activation, gelu_erf, shapes_only_init


def test_gelu_erf_equals_torch_exact_gelu():
    # wide range, including the far tails where erf saturates and the erf/erfc forms differ most
    x = np.concatenate([np.linspace(-12, 12, 20001), np.random.default_rng(0).standard_normal(4096) * 3])
    x = x.astype(np.float32)
    ours = np.asarray(jax.jit(gelu_erf)(jnp.asarray(x)))
    ref = torch.nn.functional.gelu(torch.from_numpy(x)).numpy()
    # float32 rounding: torch's vectorised erf differs between instruction sets, and at |x| = 12 one
    # ulp is 1e-6, so the bound is a few ulps relative plus 1e-6 absolute; tanh-GELU is 5e-4 off
    np.testing.assert_allclose(ours, ref, rtol=5e-7, atol=1e-6)
    assert activation("gelu") is gelu_erf


def test_gelu_erf_gradient_equals_exact_derivative():
    x = jnp.linspace(-6.0, 6.0, 241)
    grad = jax.vmap(jax.grad(gelu_erf))(x)
    phi = jnp.exp(-0.5 * x**2) / jnp.sqrt(2 * jnp.pi)
    cdf = 0.5 * (1 + jax.scipy.special.erf(x / jnp.sqrt(2.0)))
    # autodiff orders the same terms differently: a few ulps of values up to 6
    np.testing.assert_allclose(np.asarray(grad), np.asarray(cdf + x * phi), rtol=2e-6, atol=1e-6)


def test_gelu_erf_keeps_low_precision_dtype():
    assert gelu_erf(jnp.ones(3, jnp.bfloat16)).dtype == jnp.bfloat16


def test_group_norm_equals_torch_on_offset_data():
    from sculptjax.models.layers import GroupNorm

    rng = np.random.default_rng(1)
    x = (rng.standard_normal((2, 5, 7, 48)) * 3 + 10).astype(np.float32)  # large mean: two-pass matters
    scale, bias = rng.standard_normal(48).astype(np.float32), rng.standard_normal(48).astype(np.float32)
    ref = torch.nn.GroupNorm(6, 48, eps=1e-6)
    ref.weight.data, ref.bias.data = torch.from_numpy(scale), torch.from_numpy(bias)
    with torch.no_grad():
        want = ref(torch.from_numpy(x.transpose(0, 3, 1, 2).copy())).numpy().transpose(0, 2, 3, 1)
    params = {"params": {"scale": jnp.asarray(scale), "bias": jnp.asarray(bias)}}
    got = jax.jit(lambda p, x: GroupNorm(6, 1e-6).apply(p, x))(params, jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5, atol=1e-5)
    # (B, N, C) input: the same statistics as the (B, H, W, C) layout
    flat = GroupNorm(6, 1e-6).apply(params, jnp.asarray(x.reshape(2, 35, 48)))
    np.testing.assert_allclose(np.asarray(flat).reshape(x.shape), np.asarray(got), rtol=1e-5, atol=1e-5)


class _Params(StoredParams, nn.Module):
    @nn.compact
    def __call__(self, ids, x):
        s = self.param("s", nn.initializers.ones, ())
        b = self.param("b", nn.initializers.normal(0.02), (3,), jnp.bfloat16)
        h = Conv(3, (3, 3))(x) + Embed(5, 3)(ids)[:, None, None, :]
        return LayerNorm()(Dense(4)(h)) * s + b.astype(jnp.float32).sum()


_ARGS = (jax.ShapeDtypeStruct((2,), jnp.int32), jax.ShapeDtypeStruct((2, 4, 4, 2), jnp.float32))


def _init(*args):
    return _Params().init(jax.random.PRNGKey(0), *args)


def test_shapes_only_template_equals_flax_init_shapes():
    with shapes_only_init():
        template = jax.eval_shape(_init, *_ARGS)
    assert template == jax.eval_shape(_init, *_ARGS)


def test_stored_params_are_read_back_and_their_shapes_checked():
    params = jax.eval_shape(_init, *_ARGS)
    assert jax.eval_shape(_Params().apply, params, *_ARGS).shape == (2, 4, 4, 4)
    params["params"]["Dense_0"]["kernel"] = jax.ShapeDtypeStruct((5, 4), jnp.float32)
    with pytest.raises(flax_errors.ScopeParamShapeError):
        jax.eval_shape(_Params().apply, params, *_ARGS)
