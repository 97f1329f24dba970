"""Torch-compatible building blocks: convolutions with explicit pads, GroupNorm, activations,
2x down/upsampling (diffusers ``Downsample2D`` / ``Upsample2D``). Arrays are NHWC.

Why explicit pads: a stride-2 conv with ``padding='SAME'`` pads (0, 1) where torch's ``padding=1``
pads (1, 1), so every conv here states its pads as torch does.
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
from typing import Callable, Iterator, Optional, Tuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax import errors as flax_errors
from flax.core import meta
from jaxtyping import Array, Float

from sculptjax.errors import ConfigError

__all__ = ["StoredParams", "shapes_only_init", "Dense", "Conv", "Embed", "conv2d", "GroupNorm", "LayerNorm",
           "activation", "Downsample2D", "Upsample2D", "nearest_resize"]


_SHAPES_ONLY: contextvars.ContextVar[bool] = contextvars.ContextVar("sculptjax_shapes_only_init", default=False)


@contextlib.contextmanager
def shapes_only_init() -> Iterator[None]:
    """Within it, :class:`StoredParams` modules create each new parameter as zeros of the shape and
    dtype its initialiser would return, without drawing a key or tracing the initialiser: for
    ``jax.eval_shape`` of ``init`` (the parameter tree, ``models.convert.init_template``), where only
    the shapes and dtypes are kept."""
    token = _SHAPES_ONLY.set(True)
    try:
        yield
    finally:
        _SHAPES_ONLY.reset(token)


@functools.lru_cache(maxsize=1024)
def _init_aval(init_fn, init_args, init_kwargs) -> jax.ShapeDtypeStruct:
    return jax.eval_shape(lambda: init_fn(jax.random.key(0), *init_args, **dict(init_kwargs)))


def _is_shape(shape) -> bool:
    return isinstance(shape, tuple) and all(isinstance(d, (int, np.integer)) for d in shape)


class StoredParams:
    """Mixin for a flax module whose ``self.param(name, init, shape, ...)`` calls follow flax's
    initialiser convention ``init(key, shape, dtype)``.

    When the parameter already exists (``apply``), it is read back and its shape compared with
    ``shape``. Flax itself checks the shape by tracing ``init`` again under ``jax.eval_shape``, on
    every call of every parameter: a large part of the time it takes to trace a network's ``apply``.
    The error on a mismatch is flax's (``ScopeParamShapeError``). A new parameter is flax's own
    path, or zeros under :func:`shapes_only_init`.
    """

    def param(self, name, init_fn, *init_args, unbox=True, **init_kwargs):
        shape = init_args[0] if init_args else init_kwargs.get("shape")
        if self.scope is None or not _is_shape(shape):
            return super().param(name, init_fn, *init_args, unbox=unbox, **init_kwargs)
        if self.has_variable("params", name):
            self.scope.reserve(name, "params")
            value = self.get_variable("params", name)
            if np.shape(meta.unbox(value)) != tuple(shape):
                raise flax_errors.ScopeParamShapeError(name, self.scope.path_text, np.shape(meta.unbox(value)),
                                                       tuple(shape))
            return meta.unbox(value) if unbox else value
        if _SHAPES_ONLY.get() and self.is_mutable_collection("params"):
            try:
                aval = _init_aval(init_fn, init_args, tuple(sorted(init_kwargs.items())))
            except TypeError:  # an unhashable argument
                aval = _init_aval.__wrapped__(init_fn, init_args, tuple(sorted(init_kwargs.items())))
            if isinstance(aval, jax.ShapeDtypeStruct):
                self.scope.reserve(name, "params")
                value = jax.lax.broadcast(np.zeros((), aval.dtype), aval.shape)  # one op, as jnp.zeros traces several
                self.scope.put_variable("params", name, value)
                return value
        return super().param(name, init_fn, *init_args, unbox=unbox, **init_kwargs)


class Dense(StoredParams, nn.Dense):
    """``flax.linen.Dense`` (same parameters and numbers) with :class:`StoredParams`."""


class Conv(StoredParams, nn.Conv):
    """``flax.linen.Conv`` (same parameters and numbers) with :class:`StoredParams`."""


class Embed(StoredParams, nn.Embed):
    """``flax.linen.Embed`` (same parameters and numbers) with :class:`StoredParams`."""


def conv2d(features: int, kernel: int = 3, *, stride: int = 1, padding: int | Tuple[Tuple[int, int], Tuple[int, int]] = None,
           use_bias: bool = True, dtype=jnp.float32, name: Optional[str] = None) -> Conv:
    """``torch.nn.Conv2d(in, features, kernel, stride, padding)`` as a flax ``nn.Conv`` (:class:`Conv`,
    HWIO kernel).

    ``padding`` defaults to ``(kernel - 1) // 2`` on every side, like diffusers' 3x3 / 1x1 convs.
    """
    if padding is None:
        padding = (kernel - 1) // 2
    pads = ((padding, padding), (padding, padding)) if isinstance(padding, int) else tuple(padding)
    return Conv(features, (kernel, kernel), strides=(stride, stride), padding=pads, use_bias=use_bias,
                dtype=dtype, name=name)


class GroupNorm(StoredParams, nn.Module):
    """``torch.nn.GroupNorm(num_groups, C, eps)`` over NHWC; statistics in float32, two-pass variance.

    (B, ..., C) -> same shape. Params: ``scale`` (C,), ``bias`` (C,) (torch ``weight``, ``bias``).
    Statistics are reduced per channel over the positions first (contiguous rows in NHWC), then
    per group over the few channel sums, and the output is one multiply-add per element with
    per-channel factors, as torch's CPU kernel computes it: faster on XLA:CPU than reducing the
    (…, G, C/G) view directly, and the same numbers to float rounding.
    """

    num_groups: int
    epsilon: float = 1e-5
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: Float[Array, "B *S C"]) -> Float[Array, "B *S C"]:
        c = x.shape[-1]
        if c % self.num_groups:
            raise ConfigError(f"GroupNorm: {c} channels are not divisible into {self.num_groups} groups")
        scale = self.param("scale", nn.initializers.ones, (c,), jnp.float32).astype(jnp.float32)
        bias = self.param("bias", nn.initializers.zeros, (c,), jnp.float32).astype(jnp.float32)
        b, g = x.shape[0], self.num_groups
        xf = x.astype(jnp.float32).reshape(b, -1, c)
        count = np.float32(xf.shape[1] * (c // g))  # numpy scalars trace as literals, jnp ones as arrays made eagerly

        def per_channel(group_stat):  # (B, G) -> (B, 1, C)
            return jnp.repeat(group_stat, c // g, axis=1)[:, None, :]

        mean = per_channel(jnp.sum(xf, axis=1).reshape(b, g, c // g).sum(-1) / count)
        d = xf - mean
        var = jnp.sum(d * d, axis=1).reshape(b, g, c // g).sum(-1) / count
        a = per_channel(jax.lax.rsqrt(var + np.float32(self.epsilon))) * scale
        y = xf * a + (bias - mean * a)  # torch's formula too; one pass that does not keep d
        return y.reshape(x.shape).astype(self.dtype)


class LayerNorm(StoredParams, nn.Module):
    """``torch.nn.LayerNorm(C, eps)`` over the last axis; statistics and the affine map in float32,
    the output in ``dtype`` (None: the input's). Params ``scale``, ``bias``. (flax's LayerNorm
    reduces in float32 too, but mixes its float32 statistics with reduced-precision parameters
    implicitly, which strict dtype promotion refuses.)"""

    epsilon: float = 1e-5
    use_affine: bool = True
    dtype: Optional[jnp.dtype] = jnp.float32

    @nn.compact
    def __call__(self, x: Float[Array, "... C"]) -> Float[Array, "... C"]:
        xf = x.astype(jnp.float32)
        mean = jnp.mean(xf, axis=-1, keepdims=True)
        var = jnp.mean(jnp.square(xf - mean), axis=-1, keepdims=True)
        y = (xf - mean) * jax.lax.rsqrt(var + np.float32(self.epsilon))
        if self.use_affine:
            c = x.shape[-1]
            y = y * self.param("scale", nn.initializers.ones, (c,), jnp.float32).astype(jnp.float32)
            y = y + self.param("bias", nn.initializers.zeros, (c,), jnp.float32).astype(jnp.float32)
        return y.astype(x.dtype if self.dtype is None else self.dtype)


def gelu_erf(x: Array) -> Array:
    """Exact GELU, ``0.5 x (1 + erf(x / sqrt 2))``, elementwise (Hendrycks & Gimpel 2016).

    The formula torch's GELU kernels evaluate. ``jax.nn.gelu(approximate=False)`` uses the ``erfc``
    form instead, which XLA:CPU evaluates several times slower than ``erf`` (`docs/metrics.md`);
    the two differ by float rounding only.
    """
    return 0.5 * x * (1 + jax.lax.erf(x * 0.7071067811865476))  # python floats keep x.dtype


_ACTS = {
    "silu": nn.silu,
    "swish": nn.silu,
    "gelu": gelu_erf,  # torch's default GELU is exact
    "gelu_tanh": lambda x: jax.nn.gelu(x, approximate=True),
    "relu": nn.relu,
    "mish": lambda x: x * jnp.tanh(jax.nn.softplus(x)),
    "quick_gelu": lambda x: x * jax.nn.sigmoid(jnp.asarray(1.702, x.dtype) * x),
}


def activation(name: str) -> Callable:
    """The activation function diffusers' ``get_activation(name)`` returns."""
    try:
        return _ACTS[name]
    except KeyError:
        raise ConfigError(f"unknown activation {name!r}; known: {sorted(_ACTS)}") from None


def nearest_resize(x: Float[Array, "B H W C"], size: Tuple[int, int]) -> Float[Array, "B h w C"]:
    """``F.interpolate(mode='nearest')``: output pixel i reads input floor(i * in / out)."""
    h, w = x.shape[1:3]
    oh, ow = size
    if (oh, ow) == (2 * h, 2 * w):
        return jnp.repeat(jnp.repeat(x, 2, axis=1), 2, axis=2)
    ri = (jnp.arange(oh) * h) // oh
    ci = (jnp.arange(ow) * w) // ow
    return x[:, ri][:, :, ci]


class Downsample2D(nn.Module):
    """diffusers ``Downsample2D(use_conv=True)``: 3x3 conv, stride 2, torch padding ``padding``.

    ``padding=0`` means pad (0, 1) bottom/right first, as diffusers does. Param: ``conv``.
    """

    channels: int
    padding: int = 1
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: Float[Array, "B H W C"]) -> Float[Array, "B H/2 W/2 C"]:
        pads = ((0, 1), (0, 1)) if self.padding == 0 else self.padding
        return conv2d(self.channels, 3, stride=2, padding=pads, dtype=self.dtype, name="conv")(x)


class Upsample2D(nn.Module):
    """diffusers ``Upsample2D(use_conv=True)``: nearest 2x (or to ``size``), then 3x3 conv."""

    channels: int
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: Float[Array, "B H W C"], size: Optional[Tuple[int, int]] = None):
        size = size if size is not None else (2 * x.shape[1], 2 * x.shape[2])
        x = nearest_resize(x, size)
        return conv2d(self.channels, 3, dtype=self.dtype, name="conv")(x)
