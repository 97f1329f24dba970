"""The UNet's down, mid and up blocks (diffusers ``CrossAttnDownBlock2D`` / ``DownBlock2D``,
``UNetMidBlock2DCrossAttn`` / ``UNetMidBlock2D``, ``CrossAttnUpBlock2D`` / ``UpBlock2D``).

Every block returns its output and a dict of captured injection tensors (see ``injection.py``);
down blocks also return the tuple of skip tensors the up path concatenates.
"""

from __future__ import annotations

import dataclasses
from typing import Dict, Optional, Tuple

import flax.linen as nn
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.models.injection import Injection
from sculptjax.models.layers import Downsample2D, Upsample2D
from sculptjax.models.resnet import ResnetBlock2D
from sculptjax.models.transformer import Transformer2D

__all__ = ["BlockSpec", "DownBlock", "MidBlock", "UpBlock"]


@dataclasses.dataclass(frozen=True)
class BlockSpec:
    """Static hyper-parameters of one block, resolved from a diffusers config (see ``unet_config``)."""

    cross: bool                      # has transformer layers (CrossAttn* blocks)
    num_layers: int                  # resnets (and transformers) in the block
    out_channels: int
    transformer_layers: Tuple[int, ...] = ()  # per layer, for cross blocks
    heads: int = 8
    resample: bool = False           # downsample / upsample at the end
    skip_channels: Tuple[int, ...] = ()       # up blocks: channels of each skip tensor consumed
    groups: int = 32
    eps: float = 1e-5
    act_fn: str = "silu"
    use_linear_projection: bool = False
    only_cross_attention: bool = False
    time_embedding_norm: str = "default"
    output_scale_factor: float = 1.0
    skip_time_act: bool = False
    downsample_padding: int = 1


def _resnet(spec: BlockSpec, site: str, i: int, dtype, remat: bool, out_scale: Optional[float] = None):
    cls = nn.remat(ResnetBlock2D) if remat else ResnetBlock2D
    return cls(spec.out_channels, spec.groups, spec.eps, spec.act_fn, spec.time_embedding_norm,
               spec.output_scale_factor if out_scale is None else out_scale, spec.skip_time_act,
               site=f"{site}.resnets.{i}", dtype=dtype, name=f"resnets_{i}")


def _transformer(spec: BlockSpec, site: str, i: int, dtype, remat: bool):
    return Transformer2D(spec.heads, spec.out_channels // spec.heads, spec.transformer_layers[i], spec.groups,
                         spec.use_linear_projection, spec.only_cross_attention, site=f"{site}.attentions.{i}",
                         remat=remat, dtype=dtype, name=f"attentions_{i}")


class DownBlock(nn.Module):
    """-> (h, skips tuple, captured)."""

    spec: BlockSpec
    site: str = ""
    remat: bool = False
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: Float[Array, "B H W C"], temb, context=None, inj: Optional[Injection] = None):
        s, captured, skips = self.spec, {}, []
        for i in range(s.num_layers):
            x, cap = _resnet(s, self.site, i, self.dtype, self.remat)(x, temb, inj)
            captured.update(cap)
            if s.cross:
                x, cap = _transformer(s, self.site, i, self.dtype, self.remat)(x, context, inj)
                captured.update(cap)
            skips.append(x)
        if s.resample:
            x = Downsample2D(s.out_channels, s.downsample_padding, self.dtype, name="downsamplers_0")(x)
            skips.append(x)
        return x, tuple(skips), captured


class MidBlock(nn.Module):
    """resnets_0, then (attentions_i, resnets_{i+1}) pairs. -> (h, captured)."""

    spec: BlockSpec
    site: str = "mid_block"
    remat: bool = False
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x, temb, context=None, inj: Optional[Injection] = None):
        s = self.spec
        x, captured = _resnet(s, self.site, 0, self.dtype, self.remat)(x, temb, inj)
        for i in range(s.num_layers):
            if s.cross:
                x, cap = _transformer(s, self.site, i, self.dtype, self.remat)(x, context, inj)
                captured.update(cap)
            x, cap = _resnet(s, self.site, i + 1, self.dtype, self.remat)(x, temb, inj)
            captured.update(cap)
        return x, captured


class UpBlock(nn.Module):
    """Consumes ``num_layers`` skip tensors (last first). -> (h, captured)."""

    spec: BlockSpec
    site: str = ""
    remat: bool = False
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x, skips: Tuple[Array, ...], temb, context=None, inj: Optional[Injection] = None,
                 upsample_size: Optional[Tuple[int, int]] = None):
        s, captured = self.spec, {}
        skips = list(skips)
        for i in range(s.num_layers):
            x = jnp.concatenate([x, skips.pop()], axis=-1)
            x, cap = _resnet(s, self.site, i, self.dtype, self.remat)(x, temb, inj)
            captured.update(cap)
            if s.cross:
                x, cap = _transformer(s, self.site, i, self.dtype, self.remat)(x, context, inj)
                captured.update(cap)
        if s.resample:
            x = Upsample2D(s.out_channels, self.dtype, name="upsamplers_0")(x, upsample_size)
        return x, captured
