"""BiT (Big Transfer ResNet v2 / v1.5) backbone in Flax, as transformers' ``BitBackbone``.

DPT-Hybrid (Ranftl et al. 2021) embeds images with a ResNet-50 whose convolutions are weight
standardised (Qiao et al. 2019): W_hat = (W - mean(W)) / sqrt(var(W) + eps) per output channel,
followed by GroupNorm. This module returns the feature maps of the stages named in
``out_features`` (e.g. 'stage1', 'stage2', 'stage3' at strides 4, 8, 16), NHWC.

Padding follows transformers exactly: ``global_padding=None`` pads symmetrically by
((s-1) + d(k-1)) // 2; 'SAME' pads statically when stride 1 and odd extent, otherwise
dynamically as TensorFlow (total = max((ceil(x/s)-1)s + (k-1)d + 1 - x, 0), the extra pixel at the
bottom/right); 'VALID' does not pad.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional, Tuple

import flax.linen as nn
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.errors import ConfigError
from sculptjax.models.layers import GroupNorm, StoredParams
from sculptjax.models.vit import activation

__all__ = ["BitConfig", "BitBackbone", "make_div"]


@dataclasses.dataclass(frozen=True)
class BitConfig:
    """The fields of transformers' ``BitConfig`` (defaults: DPT-Hybrid's ResNet-50 trunk)."""

    num_channels: int = 3
    embedding_size: int = 64
    hidden_sizes: Tuple[int, ...] = (256, 512, 1024)
    depths: Tuple[int, ...] = (3, 4, 9)
    layer_type: str = "bottleneck"
    hidden_act: str = "relu"
    global_padding: Optional[str] = "SAME"
    num_groups: int = 32
    embedding_dynamic_padding: bool = True
    output_stride: int = 32
    width_factor: int = 1
    out_features: Tuple[str, ...] = ("stage1", "stage2", "stage3")

    @classmethod
    def from_dict(cls, d: dict) -> "BitConfig":
        kw = {f.name: d[f.name] for f in dataclasses.fields(cls) if f.name in d}
        for k in ("hidden_sizes", "depths", "out_features"):
            if k in kw and kw[k] is not None:
                kw[k] = tuple(kw[k])
        if kw.get("out_features") is None:
            idx = d.get("out_indices")
            n = len(kw.get("depths", cls.depths))
            names = ["stem"] + [f"stage{i}" for i in range(1, n + 1)]
            kw["out_features"] = tuple(names[i] for i in idx) if idx else (names[-1],)
        if kw.get("global_padding") is not None:
            kw["global_padding"] = str(kw["global_padding"]).upper()
        if kw.get("layer_type", "bottleneck") not in ("bottleneck", "preactivation"):
            raise ConfigError(f"BiT layer_type {kw['layer_type']!r} is not 'bottleneck' or 'preactivation'")
        return cls(**kw)

    def stage_channels(self, name: str) -> int:
        """Channels of the feature map called ``name`` ('stem' or 'stageN')."""
        if name == "stem":
            return self.embedding_size
        return make_div(self.hidden_sizes[int(name[5:]) - 1] * self.width_factor)


def make_div(value: float, divisor: int = 8) -> int:
    """Round channels to a multiple of ``divisor`` as timm / transformers do."""
    new = max(divisor, int(value + divisor / 2) // divisor * divisor)
    return new + divisor if new < 0.9 * value else new


def _tf_same_pad(x: int, k: int, s: int, d: int) -> Tuple[int, int]:
    total = max((math.ceil(x / s) - 1) * s + (k - 1) * d + 1 - x, 0)
    return total // 2, total - total // 2


def _pads(padding: Optional[str], hw: Tuple[int, int], k: int, s: int, d: int):
    """Explicit (top, bottom), (left, right) pads for transformers' ``get_padding_value`` rules."""
    static = ((s - 1) + d * (k - 1)) // 2
    if padding is None:
        return ((static, static), (static, static))
    if padding == "VALID":
        return ((0, 0), (0, 0))
    if padding == "SAME":
        if s == 1 and (d * (k - 1)) % 2 == 0:
            return ((static, static), (static, static))
        return (_tf_same_pad(hw[0], k, s, d), _tf_same_pad(hw[1], k, s, d))
    raise ConfigError(f"BiT global_padding {padding!r} is not None, 'SAME' or 'VALID'")


class WSConv(StoredParams, nn.Module):
    """Weight-standardised conv (no bias): per output channel, W <- (W - mean) / sqrt(var + eps)."""

    features: int
    kernel: int
    stride: int = 1
    dilation: int = 1
    padding: Optional[str] = None
    eps: float = 1e-8

    @nn.compact
    def __call__(self, x: Float[Array, "B H W C"]) -> Float[Array, "B h w F"]:
        k = self.kernel
        w = self.param("kernel", nn.initializers.lecun_normal(), (k, k, x.shape[-1], self.features))
        mean = jnp.mean(w, axis=(0, 1, 2), keepdims=True)
        var = jnp.mean(jnp.square(w - mean), axis=(0, 1, 2), keepdims=True)
        w = (w - mean) * jax.lax.rsqrt(var + self.eps)
        pads = _pads(self.padding, x.shape[1:3], k, self.stride, self.dilation)
        return jax.lax.conv_general_dilated(
            x, w.astype(x.dtype), (self.stride, self.stride), pads, rhs_dilation=(self.dilation, self.dilation),
            dimension_numbers=("NHWC", "HWIO", "NHWC"))


def _group_norm_act(cfg: BitConfig, name: str, apply_activation: bool = True):
    """A GroupNorm whose params sit directly under ``name`` (scale, bias), then the activation."""
    gn = GroupNorm(cfg.num_groups, 1e-5, name=name)
    act = activation(cfg.hidden_act) if apply_activation else (lambda y: y)
    return lambda x: act(gn(x))


class _Downsample(nn.Module):
    cfg: BitConfig
    features: int
    stride: int
    preact: bool

    @nn.compact
    def __call__(self, x):
        x = WSConv(self.features, 1, self.stride, padding=self.cfg.global_padding, name="conv")(x)
        return x if self.preact else _group_norm_act(self.cfg, "norm", apply_activation=False)(x)


class BottleneckLayer(nn.Module):
    """ResNet v1.5 bottleneck (``layer_type='bottleneck'``, used by DPT-Hybrid)."""

    cfg: BitConfig
    features: int
    stride: int
    dilation: int
    first_dilation: int
    is_first: bool

    @nn.compact
    def __call__(self, x):
        c, mid, pad = self.cfg, make_div(self.features * 0.25), self.cfg.global_padding
        shortcut = _Downsample(c, self.features, self.stride, False, name="downsample")(x) if self.is_first else x
        h = _group_norm_act(c, "norm1")(WSConv(mid, 1, padding=pad, name="conv1")(x))
        h = _group_norm_act(c, "norm2")(WSConv(mid, 3, self.stride, self.first_dilation, pad, name="conv2")(h))
        h = _group_norm_act(c, "norm3", False)(WSConv(self.features, 1, padding=pad, name="conv3")(h))
        return activation(c.hidden_act)(h + shortcut)


class PreActBottleneckLayer(nn.Module):
    """ResNet v2 pre-activation bottleneck (``layer_type='preactivation'``)."""

    cfg: BitConfig
    features: int
    stride: int
    dilation: int
    first_dilation: int
    is_first: bool

    @nn.compact
    def __call__(self, x):
        c, mid, pad = self.cfg, make_div(self.features * 0.25), self.cfg.global_padding
        pre = _group_norm_act(c, "norm1")(x)
        shortcut = _Downsample(c, self.features, self.stride, True, name="downsample")(pre) if self.is_first else x
        h = WSConv(mid, 1, padding=pad, name="conv1")(pre)
        h = WSConv(mid, 3, self.stride, padding=pad, name="conv2")(_group_norm_act(c, "norm2")(h))
        h = WSConv(self.features, 1, padding=pad, name="conv3")(_group_norm_act(c, "norm3")(h))
        return h + shortcut


class _Embedder(nn.Module):
    cfg: BitConfig

    @nn.compact
    def __call__(self, x):
        c = self.cfg
        x = WSConv(c.embedding_size, 7, 2, padding=c.global_padding, name="convolution")(x)
        if c.global_padding != "SAME":
            x = jnp.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)))
        if c.layer_type != "preactivation":
            x = _group_norm_act(c, "norm")(x)
        if c.embedding_dynamic_padding:
            (t, b), (l, r) = _tf_same_pad(x.shape[1], 3, 2, 1), _tf_same_pad(x.shape[2], 3, 2, 1)
            x = jnp.pad(x, ((0, 0), (t, b), (l, r), (0, 0)))
        return nn.max_pool(x, (3, 3), (2, 2), padding="VALID")


class _Stage(nn.Module):
    cfg: BitConfig
    features: int
    stride: int
    dilation: int
    depth: int

    @nn.compact
    def __call__(self, x):
        layer_cls = BottleneckLayer if self.cfg.layer_type == "bottleneck" else PreActBottleneckLayer
        first_dilation = 1 if self.dilation in (1, 2) else 2
        stride = self.stride
        for i in range(self.depth):
            x = layer_cls(self.cfg, self.features, stride if i == 0 else 1, self.dilation, first_dilation,
                          i == 0, name=f"layers_{i}")(x)
            first_dilation = self.dilation
        return x


class _BitEncoder(nn.Module):
    cfg: BitConfig

    @nn.compact
    def __call__(self, x):
        c = self.cfg
        feats = []
        current_stride, dilation = 4, 1
        for i, (depth, hs) in enumerate(zip(c.depths, c.hidden_sizes)):
            stride = 1 if i == 0 else 2
            if current_stride >= c.output_stride:
                dilation *= stride
                stride = 1
            x = _Stage(c, make_div(hs * c.width_factor), stride, dilation, depth, name=f"stages_{i}")(x)
            current_stride *= stride
            feats.append(x)
        return feats


class BitBackbone(nn.Module):
    """pixels (B, H, W, C) -> tuple of the feature maps named in ``cfg.out_features`` (NHWC)."""

    cfg: BitConfig

    @nn.compact
    def __call__(self, pixels: Float[Array, "B H W C"]) -> Tuple[Float[Array, "B h w F"], ...]:
        return _BitBackboneInner(self.cfg, name="bit")(pixels)


class _BitBackboneInner(nn.Module):
    cfg: BitConfig

    @nn.compact
    def __call__(self, pixels):
        c = self.cfg
        stem = _Embedder(c, name="embedder")(pixels)
        stages = _BitEncoder(c, name="encoder")(stem)
        if c.layer_type == "preactivation":  # BitModel's final norm; not part of the feature maps
            _group_norm_act(c, "norm")(stages[-1])
        feats = {"stem": stem, **{f"stage{i + 1}": f for i, f in enumerate(stages)}}
        return tuple(feats[n] for n in c.out_features)
