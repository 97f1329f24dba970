"""diffusers ``ResnetBlock2D``: GroupNorm-act-conv twice with a time-embedding bias between.

h = conv1(act(norm1(x))) + time_emb_proj(act(temb)); h = conv2(dropout(act(norm2(h))));
out = (shortcut(x) + h) / output_scale_factor. The ``conv2`` output h (before the skip add) is the
PnP feature-injection site (see ``injection.py``).
"""

from __future__ import annotations

from typing import Dict, Optional, Tuple

import flax.linen as nn
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.errors import ConfigError
from sculptjax.models.injection import Injection, inject_site, shared_source_gate, source_chunk
from sculptjax.models.layers import Dense, GroupNorm, activation, conv2d

__all__ = ["ResnetBlock2D"]


class ResnetBlock2D(nn.Module):
    """(B, H, W, Cin), temb (B, T) -> (B, H, W, out_channels), captured dict."""

    out_channels: int
    groups: int = 32
    eps: float = 1e-5
    act_fn: str = "silu"
    time_embedding_norm: str = "default"  # or "scale_shift"
    output_scale_factor: float = 1.0
    skip_time_act: bool = False
    site: str = ""
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: Float[Array, "B H W C"], temb: Optional[Float[Array, "B T"]],
                 inj: Optional[Injection] = None) -> Tuple[Float[Array, "B H W O"], Dict[str, Array]]:
        if self.time_embedding_norm not in ("default", "scale_shift"):
            raise ConfigError(f"resnet_time_scale_shift={self.time_embedding_norm!r} is not supported "
                              "(supported: 'default', 'scale_shift')")
        act = activation(self.act_fn)

        def residual(x, temb):
            # norm1 -> conv1 (+ time embedding) -> norm2 -> conv2; modules defined inline, so that
            # both branches of nn.cond below share them
            h = act(GroupNorm(self.groups, self.eps, self.dtype, name="norm1")(x))
            h = conv2d(self.out_channels, 3, dtype=self.dtype, name="conv1")(h)
            scale_shift = None
            if temb is not None:
                t = temb if self.skip_time_act else act(temb)
                mult = 2 if self.time_embedding_norm == "scale_shift" else 1
                t = Dense(self.out_channels * mult, dtype=self.dtype, name="time_emb_proj")(t)[:, None, None, :]
                if mult == 1:
                    h = h + t
                else:
                    scale_shift = jnp.split(t, 2, axis=-1)
            h = GroupNorm(self.groups, self.eps, self.dtype, name="norm2")(h)
            if scale_shift is not None:
                scale, shift = scale_shift
                h = h * (1 + scale) + shift
            return conv2d(self.out_channels, 3, dtype=self.dtype, name="conv2")(act(h))

        captured: Dict[str, Array] = {}
        gate = shared_source_gate(inj, self.site, "resnets")
        if gate is not None:
            # injection on: every stream's conv2 output is the source's, so the residual branch
            # runs on the source chunk alone; off: on the whole batch (a real branch under scan)
            plan = inj.plan

            def source_only(mdl, x, temb):
                h = residual(source_chunk(x, plan), source_chunk(temb, plan))
                return jnp.tile(h, (plan.n_streams,) + (1,) * (h.ndim - 1))

            h = nn.cond(gate, source_only, lambda mdl, x, temb: residual(x, temb), self, x, temb)
        else:
            h = residual(x, temb)
            h, captured = inject_site(inj, self.site, h, "resnets")
        if x.shape[-1] != self.out_channels:
            x = conv2d(self.out_channels, 1, dtype=self.dtype, name="conv_shortcut")(x)
        out = x + h
        if self.output_scale_factor != 1.0:
            out = out / jnp.asarray(self.output_scale_factor, out.dtype)
        return out, captured
