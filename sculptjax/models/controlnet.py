"""``ControlNet``: diffusers' ``ControlNetModel`` in Flax (SD 1.x and SDXL configs), NHWC.

Forward (diffusers ``ControlNetModel.forward``, Zhang et al. 2023):
  h = conv_in(x) + cond_embedding(image)   (image: full-resolution condition, e.g. a depth map)
  skips = (h,) + down-block outputs; m = mid_block(h)
  down_residuals[k] = zero_conv_k(skips[k]) * s_k;  mid_residual = zero_conv_mid(m) * s_mid
with s_k = conditioning_scale, or in guess mode logspace(-1, 0, K + 1)[k] * conditioning_scale;
``global_pool_conditions`` averages every residual over space. The residuals are what
:class:`UNet2DCondition` takes as ``down_residuals`` / ``mid_residual``.
"""

from __future__ import annotations

from typing import Mapping, Optional, Tuple

import flax.linen as nn
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.errors import InputError
from sculptjax.models.layers import conv2d
from sculptjax.models.unet import time_and_added_embedding
from sculptjax.models.unet_blocks import DownBlock, MidBlock
from sculptjax.models.unet_config import UNetConfig

__all__ = ["ControlNet", "ControlNetConditioningEmbedding"]


class ControlNetConditioningEmbedding(nn.Module):
    """conv_in, (3x3 conv, 3x3 stride-2 conv) per level with SiLU, conv_out. (B, 8h, 8w, 3) -> (B, h, w, C)."""

    features: int
    block_out_channels: Tuple[int, ...] = (16, 32, 96, 256)
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: Float[Array, "B H W Cc"]) -> Float[Array, "B h w C"]:
        boc = self.block_out_channels
        h = nn.silu(conv2d(boc[0], 3, dtype=self.dtype, name="conv_in")(x))
        for i in range(len(boc) - 1):
            h = nn.silu(conv2d(boc[i], 3, dtype=self.dtype, name=f"blocks_{2 * i}")(h))
            h = nn.silu(conv2d(boc[i + 1], 3, stride=2, dtype=self.dtype, name=f"blocks_{2 * i + 1}")(h))
        return conv2d(self.features, 3, dtype=self.dtype, name="conv_out")(h)


class ControlNet(nn.Module):
    """The ControlNet encoder; returns (down_residuals tuple, mid_residual), NHWC."""

    config: UNetConfig
    dtype: jnp.dtype = jnp.float32
    remat: bool = False

    @nn.compact
    def __call__(self, sample: Float[Array, "B h w Cin"], timesteps, encoder_hidden_states: Float[Array, "B M D"],
                 controlnet_cond: Float[Array, "B H W Cc"], *, conditioning_scale=1.0,
                 added_cond: Optional[Mapping[str, Array]] = None, guess_mode: bool = False):
        """Args:
          sample: (B, h, w, in_channels) latents; timesteps scalar or (B,).
          encoder_hidden_states: (B, M, cross_attention_dim).
          controlnet_cond: (B, H, W, conditioning_channels) condition image in [0, 1] (H = 8h for
            the standard embedding with 3 stride-2 convs), RGB order (flipped here for 'bgr' configs).
          conditioning_scale: scalar (traced) multiplier of every residual.
          added_cond: SDXL ``{'text_embeds', 'time_ids'}``.
          guess_mode: static; diffusers' guess-mode scales.
        Returns:
          (down residuals: one (B, h_k, w_k, C_k) per UNet skip tensor, mid residual (B, h/8, w/8, C)).
        """
        cfg, dt = self.config, self.dtype
        if sample.ndim != 4 or sample.shape[-1] != cfg.in_channels:
            raise InputError(f"ControlNet sample must be NHWC with {cfg.in_channels} channels, got {sample.shape}")
        if controlnet_cond.ndim != 4 or controlnet_cond.shape[-1] != cfg.conditioning_channels:
            raise InputError(f"controlnet_cond must be NHWC with {cfg.conditioning_channels} channels, "
                             f"got {controlnet_cond.shape}")
        B = sample.shape[0]
        if controlnet_cond.shape[0] != B:
            raise InputError(f"controlnet_cond batch {controlnet_cond.shape[0]} != sample batch {B}")
        cond = controlnet_cond[..., ::-1] if cfg.bgr_conditioning else controlnet_cond
        emb = time_and_added_embedding(self, cfg, timesteps, B, added_cond, dt)
        ctx = encoder_hidden_states.astype(dt)
        h = conv2d(cfg.block_out_channels[0], cfg.conv_in_kernel, dtype=dt, name="conv_in")(sample.astype(dt))
        ce = ControlNetConditioningEmbedding(cfg.block_out_channels[0], cfg.conditioning_embedding_out_channels,
                                             dt, name="controlnet_cond_embedding")(cond.astype(dt))
        if ce.shape[1:3] != h.shape[1:3]:
            raise InputError(f"controlnet_cond {controlnet_cond.shape[1:3]} embeds to {ce.shape[1:3]}, but the "
                             f"latents are {h.shape[1:3]}: give the condition at 8x the latent size")
        h = h + ce
        skips = [h]
        for i, spec in enumerate(cfg.down_blocks):
            h, res, _ = DownBlock(spec, f"down_blocks.{i}", self.remat, dt, name=f"down_blocks_{i}")(h, emb, ctx)
            skips.extend(res)
        if cfg.mid_block is not None:
            h, _ = MidBlock(cfg.mid_block, "mid_block", self.remat, dt, name="mid_block")(h, emb, ctx)
        down = [conv2d(s.shape[-1], 1, dtype=dt, name=f"controlnet_down_blocks_{k}")(s) for k, s in enumerate(skips)]
        mid = conv2d(h.shape[-1], 1, dtype=dt, name="controlnet_mid_block")(h)
        scale = jnp.asarray(conditioning_scale, jnp.float32)
        if guess_mode and not cfg.global_pool_conditions:
            scales = jnp.logspace(-1.0, 0.0, len(down) + 1, dtype=jnp.float32) * scale
        else:
            scales = jnp.broadcast_to(scale, (len(down) + 1,))
        down = [d * scales[k].astype(d.dtype) for k, d in enumerate(down)]
        mid = mid * scales[-1].astype(mid.dtype)
        if cfg.global_pool_conditions:
            down = [jnp.mean(d, axis=(1, 2), keepdims=True) for d in down]
            mid = jnp.mean(mid, axis=(1, 2), keepdims=True)
        return tuple(down), mid

    def example_inputs(self, sample_shape=(1, 8, 8), seq_len: int = 4):
        """((sample, t, ctx, cond image), kwargs) zeros for init / eval_shape."""
        cfg = self.config
        B, h, w = sample_shape
        f = 2 ** (len(cfg.conditioning_embedding_out_channels) - 1)
        x = jnp.zeros((B, h, w, cfg.in_channels), self.dtype)
        ctx = jnp.zeros((B, seq_len, cfg.cross_attention_dim), self.dtype)
        img = jnp.zeros((B, h * f, w * f, cfg.conditioning_channels), self.dtype)
        added = None
        if cfg.addition_embed_type == "text_time":
            d_text = cfg.projection_class_embeddings_input_dim - 6 * cfg.addition_time_embed_dim
            added = {"text_embeds": jnp.zeros((B, d_text), jnp.float32), "time_ids": jnp.zeros((B, 6), jnp.float32)}
        return (x, jnp.zeros((B,), jnp.float32), ctx, img), {"added_cond": added}

    def init_params(self, key, sample_shape=(1, 8, 8)):
        args, kwargs = self.example_inputs(sample_shape)
        return self.init(key, *args, **kwargs)["params"]
