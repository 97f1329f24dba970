"""ViT (DINO ViT-S/16 and friends) as a Flax module mirroring transformers' ``ViTModel``.

Notation: B batch, H W input height/width (pixels), P patch size, h = H // P, w = W // P the patch
grid, N = h * w patch tokens (+1 CLS token), D hidden size, E heads, Dh = D / E.

Dosovitskiy et al. 2021 (ViT) eq. 1-4: z_0 = [x_cls; x_p E] + E_pos, z_l' = MSA(LN(z_{l-1})) + z_{l-1},
z_l = MLP(LN(z_l')) + z_l', y = LN(z_L). DINO (Caron et al. 2021) uses y[:, 0] as the image embedding.

Position embeddings are interpolated (bicubic, torch ``align_corners=False`` semantics, as
transformers' ``interpolate_pos_encoding``) whenever the patch grid differs from the trained one.
The module tree mirrors the on-disk transformers names (``encoder.layer.0.attention.attention.query``);
:func:`load_dino` also accepts the transformers-5 in-memory names (``layers.0.attention.q_proj``).
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Optional, Tuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from sculptjax.errors import ConfigError
from sculptjax.models.attention import scaled_dot_product_attention
from sculptjax.models.layers import Conv, Dense, LayerNorm, StoredParams, gelu_erf

__all__ = [
    "ViTConfig",
    "ViTModel",
    "ViTLayer",
    "activation",
    "resize_matrix",
    "resize_torch",
    "load_dino",
]


# --------------------------------------------------------------------------------------------
# torch-compatible resampling (no antialias), used for position embeddings and DPT's upsampling
# --------------------------------------------------------------------------------------------


def _cubic(x: np.ndarray, a: float) -> np.ndarray:
    """Keys' cubic convolution kernel with parameter ``a`` (torch: -0.75, PIL: -0.5)."""
    x = np.abs(x)
    return np.where(x <= 1, ((a + 2) * x - (a + 3)) * x * x + 1,
                    np.where(x < 2, ((a * x - 5 * a) * x + 8 * a) * x - 4 * a, 0.0))


def resize_matrix(n_in: int, n_out: int, method: str = "bilinear", align_corners: bool = False) -> np.ndarray:
    """The (n_out, n_in) matrix of torch's ``F.interpolate`` along one axis (no antialiasing).

    method: 'bilinear' (torch ``upsample_bilinear2d``) or 'bicubic' (``upsample_bicubic2d``, A=-0.75).
    """
    m = np.zeros((n_out, n_in), np.float64)
    dst = np.arange(n_out, dtype=np.float64)
    if align_corners:
        scale = (n_in - 1) / (n_out - 1) if n_out > 1 else 0.0
        src = dst * scale
    else:
        src = (dst + 0.5) * (n_in / n_out) - 0.5
    if method == "bilinear":
        if not align_corners:
            src = np.maximum(src, 0.0)
        i0 = np.floor(src).astype(np.int64)
        i0 = np.minimum(i0, n_in - 1)
        i1 = np.minimum(i0 + 1, n_in - 1)
        l1 = src - i0
        np.add.at(m, (np.arange(n_out), i0), 1.0 - l1)
        np.add.at(m, (np.arange(n_out), i1), l1)
    elif method == "bicubic":
        i0 = np.floor(src).astype(np.int64)
        t = src - i0
        for k in range(-1, 3):
            idx = np.clip(i0 + k, 0, n_in - 1)
            np.add.at(m, (np.arange(n_out), idx), _cubic(t - k, -0.75))
    else:
        raise ConfigError(f"resize method {method!r} is not one of 'bilinear', 'bicubic'")
    return m.astype(np.float32)


def resize_torch(x: Float[Array, "*B H W C"], size: Tuple[int, int], method: str = "bilinear",
                 align_corners: bool = False) -> Float[Array, "*B h w C"]:
    """Resize the two axes before the channel axis as torch's ``F.interpolate`` (NHWC layout)."""
    h_in, w_in = x.shape[-3], x.shape[-2]
    if (h_in, w_in) == tuple(size):
        return x
    mh = jnp.asarray(resize_matrix(h_in, size[0], method, align_corners))
    mw = jnp.asarray(resize_matrix(w_in, size[1], method, align_corners))
    hp = jax.lax.Precision.HIGHEST
    x = jnp.einsum("oh,...hwc->...owc", mh.astype(x.dtype), x, precision=hp)
    return jnp.einsum("pw,...hwc->...hpc", mw.astype(x.dtype), x, precision=hp)


def activation(name: str):
    """The activation function transformers calls ``name`` (exact GELU for 'gelu', as torch)."""
    table = {
        "gelu": gelu_erf,
        "gelu_new": lambda x: jax.nn.gelu(x, approximate=True),
        "gelu_pytorch_tanh": lambda x: jax.nn.gelu(x, approximate=True),
        "quick_gelu": lambda x: x * jax.nn.sigmoid(1.702 * x),
        "relu": jax.nn.relu,
        "silu": jax.nn.silu,
        "swish": jax.nn.silu,
        "tanh": jnp.tanh,
    }
    if name not in table:
        raise ConfigError(f"activation {name!r} is not supported (known: {', '.join(sorted(table))})")
    return table[name]


# --------------------------------------------------------------------------------------------
# config and modules
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ViTConfig:
    """The fields of transformers' ``ViTConfig`` the forward pass needs (defaults: DINO ViT-S/16)."""

    hidden_size: int = 384
    num_hidden_layers: int = 12
    num_attention_heads: int = 6
    intermediate_size: int = 1536
    hidden_act: str = "gelu"
    layer_norm_eps: float = 1e-12
    image_size: int = 224
    patch_size: int = 16
    num_channels: int = 3
    qkv_bias: bool = True

    @classmethod
    def from_dict(cls, d: dict) -> "ViTConfig":
        """Build from a ``config.json`` dict (unknown keys ignored; sizes may be ints or pairs)."""
        kw = {f.name: d[f.name] for f in dataclasses.fields(cls) if f.name in d}
        for k in ("image_size", "patch_size"):
            if isinstance(kw.get(k), (list, tuple)):
                v = kw[k]
                if v[0] != v[1]:
                    raise ConfigError(f"config.json {k}={v}: only square {k} is supported")
                kw[k] = int(v[0])
        return cls(**kw)


class SelfAttention(nn.Module):
    """Multi-head self-attention with ViT's names (query/key/value); returns the merged heads."""

    hidden_size: int
    num_heads: int
    qkv_bias: bool = True

    @nn.compact
    def __call__(self, x: Float[Array, "B T D"]) -> Float[Array, "B T D"]:
        b, t, d = x.shape
        dh = self.hidden_size // self.num_heads
        projs = [DenseParams(self.hidden_size, self.qkv_bias, name=n)(d) for n in ("query", "key", "value")]
        q, k, v = (y.reshape(b, t, self.num_heads, dh) for y in fused_dense(x, projs))
        return scaled_dot_product_attention(q, k, v).reshape(b, t, self.hidden_size)


class DenseParams(StoredParams, nn.Module):
    """The (Din, Dout) kernel and (Dout,) bias of an ``nn.Dense`` (same names), not applied.

    For ``fused_dense``: projections of one input declared as separate layers (so that the
    parameter tree keeps the checkpoint's names) but computed as one product.
    """

    features: int
    use_bias: bool = True

    @nn.compact
    def __call__(self, in_features: int):
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (in_features, self.features))
        bias = self.param("bias", nn.initializers.zeros, (self.features,)) if self.use_bias else None
        return kernel, bias


def fused_dense(x: Float[Array, "... Din"], projs) -> Tuple[Float[Array, "... Dout"], ...]:
    """x @ [W_1 .. W_n] + [b_1 .. b_n] as one matrix product, split back into the n outputs.

    projs: (kernel, bias or None) pairs of ``DenseParams``. One GEMM instead of n: XLA:CPU runs
    the n products of the same input as separate kernels.
    """
    dtype = jnp.result_type(x, *[k for k, _ in projs])
    kernel = jnp.concatenate([k.astype(dtype) for k, _ in projs], axis=1)
    bias = jnp.concatenate([(b if b is not None else jnp.zeros(k.shape[1])).astype(dtype) for k, b in projs])
    y = jnp.dot(x.astype(dtype), kernel) + bias
    return tuple(jnp.split(y, np.cumsum([k.shape[1] for k, _ in projs])[:-1].tolist(), axis=-1))


class _Attention(nn.Module):
    cfg: ViTConfig

    @nn.compact
    def __call__(self, x):
        c = self.cfg
        y = SelfAttention(c.hidden_size, c.num_attention_heads, c.qkv_bias, name="attention")(x)
        return _Dense(c.hidden_size, name="output")(y)


class _Dense(nn.Module):
    """A module holding one Dense named 'dense' (transformers' ``*.output.dense`` nesting)."""

    features: int

    @nn.compact
    def __call__(self, x):
        return Dense(self.features, name="dense")(x)


class ViTLayer(nn.Module):
    """One pre-norm transformer block (transformers ``ViTLayer``): x + MSA(LN x), then + MLP(LN x)."""

    cfg: ViTConfig

    @nn.compact
    def __call__(self, x: Float[Array, "B T D"]) -> Float[Array, "B T D"]:
        c = self.cfg
        h = LayerNorm(c.layer_norm_eps, dtype=None, name="layernorm_before")(x)
        x = x + _Attention(c, name="attention")(h)
        h = LayerNorm(c.layer_norm_eps, dtype=None, name="layernorm_after")(x)
        h = activation(c.hidden_act)(_Dense(c.intermediate_size, name="intermediate")(h))
        return x + _Dense(c.hidden_size, name="output")(h)


class ViTEncoder(nn.Module):
    """The stack of ``ViTLayer``; returns the output of every layer (for DPT's taps)."""

    cfg: ViTConfig

    @nn.compact
    def __call__(self, x: Float[Array, "B T D"]) -> Tuple[Float[Array, "B T D"], ...]:
        outs = []
        for i in range(self.cfg.num_hidden_layers):
            x = ViTLayer(self.cfg, name=f"layer_{i}")(x)
            outs.append(x)
        return tuple(outs)


def interpolate_pos_embed(pos: Float[Array, "1 T D"], grid: Tuple[int, int], method: str = "bicubic",
                          start: int = 1) -> Float[Array, "1 T2 D"]:
    """Resample the patch part of a (1, start + n*n, D) position table onto an (h, w) grid."""
    n = pos.shape[1] - start
    side = int(math.isqrt(n))
    if side * side != n:
        raise ConfigError(f"position embedding of {n} patch tokens is not a square grid")
    if (side, side) == tuple(grid):
        return pos
    g = pos[0, start:].reshape(side, side, -1)
    g = resize_torch(g, grid, method=method, align_corners=False)
    return jnp.concatenate([pos[:, :start], g.reshape(1, grid[0] * grid[1], -1)], axis=1)


class ViTEmbeddings(StoredParams, nn.Module):
    """CLS token + patch projection (PxP conv, stride P) + (interpolated) position embeddings."""

    cfg: ViTConfig

    @nn.compact
    def __call__(self, pixels: Float[Array, "B H W C"]) -> Float[Array, "B T D"]:
        c = self.cfg
        p = c.patch_size
        n = (c.image_size // p) ** 2
        cls = self.param("cls_token", nn.initializers.normal(0.02), (1, 1, c.hidden_size))
        pos = self.param("position_embeddings", nn.initializers.normal(0.02), (1, n + 1, c.hidden_size))
        x = _PatchEmbeddings(c, name="patch_embeddings")(pixels)
        b, h, w, d = x.shape
        x = x.reshape(b, h * w, d)
        x = jnp.concatenate([jnp.broadcast_to(cls.astype(x.dtype), (b, 1, d)), x], axis=1)
        return x + interpolate_pos_embed(pos, (h, w)).astype(x.dtype)


class _PatchEmbeddings(nn.Module):
    cfg: ViTConfig

    @nn.compact
    def __call__(self, pixels):
        p = self.cfg.patch_size
        return Conv(self.cfg.hidden_size, (p, p), strides=(p, p), padding="VALID", name="projection")(pixels)


class ViTModel(nn.Module):
    """transformers ``ViTModel`` without pooler: pixels (normalised, NHWC) -> LN(z_L), (B, 1+N, D).

    ``__call__(pixels, return_all=False)``: with ``return_all`` also returns the tuple of every
    layer's (pre-final-norm) output.
    """

    cfg: ViTConfig

    @nn.compact
    def __call__(self, pixels: Float[Array, "B H W C"], return_all: bool = False):
        x = ViTEmbeddings(self.cfg, name="embeddings")(pixels)
        outs = ViTEncoder(self.cfg, name="encoder")(x)
        y = LayerNorm(self.cfg.layer_norm_eps, dtype=None, name="layernorm")(outs[-1])
        return (y, outs) if return_all else y

    def embed(self, params, pixels: Float[Array, "B H W C"]) -> Float[Array, "B D"]:
        """DINO's image embedding: the CLS token of the final layer norm's output."""
        return self.apply({"params": params}, pixels)[:, 0]


# --------------------------------------------------------------------------------------------
# loading
# --------------------------------------------------------------------------------------------

# transformers 5 renames ViT modules in memory; files on disk keep the old names. Map in-memory
# names (and a leading 'vit.' of task heads) to the on-disk form our module tree mirrors.
_VIT_MEMORY_NAMES = [
    (r"^(?:encoder\.)?layers\.(\d+)\.attention\.q_proj\.", r"encoder.layer.\1.attention.attention.query."),
    (r"^(?:encoder\.)?layers\.(\d+)\.attention\.k_proj\.", r"encoder.layer.\1.attention.attention.key."),
    (r"^(?:encoder\.)?layers\.(\d+)\.attention\.v_proj\.", r"encoder.layer.\1.attention.attention.value."),
    (r"^(?:encoder\.)?layers\.(\d+)\.attention\.o_proj\.", r"encoder.layer.\1.attention.output.dense."),
    (r"^(?:encoder\.)?layers\.(\d+)\.mlp\.fc1\.", r"encoder.layer.\1.intermediate.dense."),
    (r"^(?:encoder\.)?layers\.(\d+)\.mlp\.fc2\.", r"encoder.layer.\1.output.dense."),
    (r"^(?:encoder\.)?layers\.(\d+)\.", r"encoder.layer.\1."),
]


def vit_key_to_disk(key: str, prefix: str = "") -> Optional[str]:
    """Normalise one ViT state-dict key to the on-disk transformers name (None drops it).

    ``prefix`` is a leading module name to strip (``'vit.'`` for task heads, ``'dpt.'`` in DPT).
    Pooler and mask-token weights (unused by the embedding) are dropped.
    """
    if prefix and key.startswith(prefix):
        key = key[len(prefix):]
    for pat, rep in _VIT_MEMORY_NAMES:
        new = re.sub(pat, rep, key)
        if new != key:
            key = new
            break
    if key.startswith(("pooler.", "embeddings.mask_token")):
        return None
    return key


def load_dino(path="facebook/dino-vits16", *, dtype=jnp.float32, allow_pickle: bool = False,
              variant: Optional[str] = None):
    """Load a transformers ViT folder (DINO ViT-S/16 by default) -> ``(ViTModel, params)``.

    ``path``: a folder with ``config.json`` (model_type 'vit' or 'dino') and ``model.safetensors``,
    or a repo id found in the local Hugging Face cache. Raises MissingWeightsError (showing the
    expected layout and the repo id) or WeightsError (wrong model type, bad keys). ``allow_pickle``:
    also read a ``pytorch_model.bin`` (torch ``weights_only=True``) when there is no safetensors file;
    ``variant='fp16'`` reads ``model.fp16.safetensors``. ``dtype``: a dtype or a precision name.
    """
    from sculptjax.models.vision_loading import load_hf_folder

    cfg_dict, sd, where = load_hf_folder(path, "facebook/dino-vits16", ("vit", "dino", "vit_msn"), "ViTModel",
                                         allow_pickle=allow_pickle, variant=variant)
    cfg = ViTConfig.from_dict(cfg_dict)
    prefix = "vit." if any(k.startswith("vit.") for k in sd) else ""
    module = ViTModel(cfg)
    from sculptjax.models.vision_loading import convert_state_dict

    params = convert_state_dict(module, sd, (1, cfg.image_size, cfg.image_size, cfg.num_channels), where,
                                key_map=lambda k: vit_key_to_disk(k, prefix),
                                ignore=(r"classifier\..*",), dtype=dtype)
    return module, params
