"""The numerics policy: which dtype each network's parameters and activations use.

One policy for every loader and network (``docs/precision.md``). A ``Precision`` names the dtype
of parameters (``param_dtype``) and of activations (``compute_dtype``); ``resolve_precision``
turns the user's option (``auto | fp32 | bf16 | fp16``) into one. ``auto`` is bf16 on a GPU or
TPU and fp32 on the CPU (XLA:CPU has no fast bf16 matrix kernels). Whatever the precision, the
numerically fragile computations stay in float32: normalisation statistics, the attention
softmax, timestep embeddings, the scheduler's arithmetic and the DDIM-inversion trajectory, the
classifier-free-guidance combination, blend-in masks, the VAE decode under fp16 (the SDXL VAE
overflows there), volume-rendering weights and the hash-grid gradients.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import jax
import jax.numpy as jnp

from sculptjax.errors import ConfigError

__all__ = ["PRECISION_NAMES", "Precision", "resolve_precision", "FP32", "cast_floating", "floating_dtype",
           "to_float32", "vae_precision", "param_dtype_of"]

PRECISION_NAMES = ("auto", "fp32", "bf16", "fp16")
"""The values a ``precision`` option may take."""

_DTYPES = {"fp32": jnp.float32, "bf16": jnp.bfloat16, "fp16": jnp.float16}


@dataclass(frozen=True)
class Precision:
    """A resolved precision: ``name`` is 'fp32', 'bf16' or 'fp16' (never 'auto').

    ``param_dtype`` is the dtype weights are stored in on the device, ``compute_dtype`` the dtype
    of activations and matrix products; the float32 parts of the policy ignore both.
    """

    name: str

    def __post_init__(self):
        if self.name not in _DTYPES:
            raise ConfigError(f"precision={self.name!r}: a resolved precision is one of {sorted(_DTYPES)}")

    @property
    def param_dtype(self) -> jnp.dtype:
        return jnp.dtype(_DTYPES[self.name])

    @property
    def compute_dtype(self) -> jnp.dtype:
        return jnp.dtype(_DTYPES[self.name])

    @property
    def is_reduced(self) -> bool:
        """True for bf16 and fp16."""
        return self.name != "fp32"


FP32 = Precision("fp32")
"""Full float32: the CPU default and the metrics' default."""


def resolve_precision(name: "str | Precision" = "auto", backend: Optional[str] = None) -> Precision:
    """The ``Precision`` an option names; ``auto`` is bf16 on 'gpu'/'tpu' and fp32 on 'cpu'.

    ``backend`` defaults to ``jax.default_backend()``.
    """
    if isinstance(name, Precision):
        return name
    if not isinstance(name, str) or name.lower() not in PRECISION_NAMES:
        raise ConfigError(f"precision={name!r}: use one of {', '.join(PRECISION_NAMES)}")
    name = name.lower()
    if name == "auto":
        backend = backend or jax.default_backend()
        return Precision("fp32" if backend == "cpu" else "bf16")
    return Precision(name)


def cast_floating(tree, dtype):
    """``tree`` with every floating leaf cast to ``dtype`` (integer and boolean leaves unchanged)."""
    dtype = jnp.dtype(dtype)

    def cast(a):
        return a.astype(dtype) if jnp.issubdtype(jnp.result_type(a), jnp.floating) else a

    return jax.tree_util.tree_map(cast, tree)


def to_float32(tree):
    """``cast_floating(tree, float32)``: the way into a float32 island of the policy (scheduler
    arithmetic, the CFG combination, latents between steps)."""
    return cast_floating(tree, jnp.float32)


def floating_dtype(tree) -> jnp.dtype:
    """The dtype of the first floating leaf of ``tree`` (a parameter tree's storage dtype);
    float32 when it has none. Networks without a ``dtype`` field compute in it once their input is
    cast to it (flax promotes a layer's input and parameters to one dtype)."""
    for a in jax.tree_util.tree_leaves(tree):
        if jnp.issubdtype(jnp.result_type(a), jnp.floating):
            return jnp.dtype(jnp.result_type(a))
    return jnp.dtype(jnp.float32)


def vae_precision(precision: "str | Precision", force_upcast: bool = True) -> Precision:
    """The precision the VAE runs in: fp32 under fp16 when ``force_upcast`` (the SDXL VAE's
    activations overflow fp16's 65504; diffusers' ``force_upcast`` config flag does the same),
    else ``precision`` itself (bf16 has float32's range)."""
    p = resolve_precision(precision)
    return FP32 if p.name == "fp16" and force_upcast else p


def param_dtype_of(dtype_or_precision) -> jnp.dtype:
    """The parameter dtype a loader's ``dtype`` argument names: a dtype itself, or a precision
    ('fp32' | 'bf16' | 'fp16' | 'auto', or a ``Precision``) by its ``param_dtype``."""
    if isinstance(dtype_or_precision, (str, Precision)) and (
            isinstance(dtype_or_precision, Precision) or dtype_or_precision.lower() in PRECISION_NAMES):
        return resolve_precision(dtype_or_precision).param_dtype
    return jnp.dtype(dtype_or_precision)
