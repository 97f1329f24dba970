"""``UNet2DCondition``: diffusers' ``UNet2DConditionModel`` in Flax (SD 1.x/2.x, SDXL, Zero-1-to-3),
NHWC, with ControlNet residuals and explicit Plug-and-Play injection.

Forward (diffusers ``UNet2DConditionModel.forward``):
  emb = time_embedding(timestep_embedding(t)) [+ add_embedding([text_embeds, proj(time_ids)])]
  h = conv_in(x); skips = (h,) + down-block outputs [+ down_residuals]
  h = mid_block(h) [+ mid_residual]
  up blocks pop len(resnets) skips each; out = conv_out(act(conv_norm_out(h))).
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict, Mapping, Optional, Sequence, Tuple

import flax.linen as nn
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.errors import ConfigError, InputError
from sculptjax.models.embeddings import TimestepEmbedding, timestep_embedding
from sculptjax.models.injection import Injection
from sculptjax.models.layers import GroupNorm, activation, conv2d
from sculptjax.models.unet_blocks import DownBlock, MidBlock, UpBlock
from sculptjax.models.unet_config import UNetConfig

__all__ = ["UNet2DCondition", "time_and_added_embedding"]


def _broadcast_t(timesteps, batch: int) -> Array:
    t = jnp.asarray(timesteps)
    if t.ndim == 0:
        t = t[None]
    return jnp.broadcast_to(t.astype(jnp.float32), (batch,))


def time_and_added_embedding(mdl: nn.Module, cfg: UNetConfig, timesteps, batch: int,
                             added_cond: Optional[Mapping[str, Array]], dtype) -> Float[Array, "B T"]:
    """Inside a compact ``__call__``: ``time_embedding`` (+ ``add_embedding``) submodules of ``mdl``."""
    t = _broadcast_t(timesteps, batch)
    t_emb = timestep_embedding(t, cfg.block_out_channels[0], flip_sin_to_cos=cfg.flip_sin_to_cos,
                               downscale_freq_shift=cfg.freq_shift)
    emb = TimestepEmbedding(cfg.time_embed_dim, cfg.act_fn, dtype, name="time_embedding")(t_emb)
    if cfg.addition_embed_type == "text_time":
        if added_cond is None or "text_embeds" not in added_cond or "time_ids" not in added_cond:
            raise InputError(f"{cfg.source}: addition_embed_type='text_time' needs added_cond="
                             "{'text_embeds': (B, D), 'time_ids': (B, 6)}")
        text = jnp.asarray(added_cond["text_embeds"])
        tids = jnp.asarray(added_cond["time_ids"])
        if text.shape[0] != batch or tids.shape[0] != batch:
            raise InputError(f"added_cond batch {text.shape[0]}/{tids.shape[0]} != sample batch {batch}")
        te = timestep_embedding(tids.reshape(-1).astype(jnp.float32), cfg.addition_time_embed_dim,
                                flip_sin_to_cos=cfg.flip_sin_to_cos, downscale_freq_shift=cfg.freq_shift)
        add = jnp.concatenate([text.astype(jnp.float32), te.reshape(batch, -1)], axis=-1)
        want = cfg.projection_class_embeddings_input_dim
        if add.shape[-1] != want:
            raise InputError(f"text_embeds ({text.shape[-1]}) + {tids.shape[1]} time_ids x "
                             f"{cfg.addition_time_embed_dim} = {add.shape[-1]} features; the config wants {want}")
        emb = emb + TimestepEmbedding(cfg.time_embed_dim, "silu", dtype, name="add_embedding")(add)
    return emb


class UNet2DCondition(nn.Module):
    """The conditional UNet. See :meth:`__call__` for shapes; :meth:`site_names` for injection sites."""

    config: UNetConfig
    dtype: jnp.dtype = jnp.float32
    remat: bool = False  # jax.checkpoint every resnet / transformer block (training memory)

    def site_names(self) -> Dict[str, Tuple[str, ...]]:
        """diffusers names of the injection sites: {'resnets': up-path resnets, 'attentions': up-path attn1}."""
        res, att = [], []
        for i, s in enumerate(self.config.up_blocks):
            for j in range(s.num_layers):
                res.append(f"up_blocks.{i}.resnets.{j}")
                if s.cross:
                    for k in range(s.transformer_layers[j]):
                        att.append(f"up_blocks.{i}.attentions.{j}.transformer_blocks.{k}.attn1")
        return {"resnets": tuple(res), "attentions": tuple(att)}

    def _all_sites(self):
        cfg, res, att = self.config, set(), set()
        groups = [(f"down_blocks.{i}", s, s.num_layers) for i, s in enumerate(cfg.down_blocks)]
        groups += [(f"up_blocks.{i}", s, s.num_layers) for i, s in enumerate(cfg.up_blocks)]
        if cfg.mid_block is not None:
            groups.append(("mid_block", cfg.mid_block, cfg.mid_block.num_layers))
        for pre, s, n in groups:
            nres = n + 1 if pre == "mid_block" else n
            res.update(f"{pre}.resnets.{j}" for j in range(nres))
            if s.cross:
                for j in range(n):
                    att.update(f"{pre}.attentions.{j}.transformer_blocks.{k}.attn1" for k in range(s.transformer_layers[j]))
        return res, att

    def _check_injection(self, inj: Injection):
        res, att = self._all_sites()
        bad = [n for n in inj.plan.resnets if n not in res] + [n for n in inj.plan.attentions if n not in att]
        if bad:
            ex = self.site_names()
            raise ConfigError(f"injection names {bad} are not sites of this UNet; e.g. {ex['resnets'][:2]} "
                              f"and {ex['attentions'][:1]} (see UNet2DCondition.site_names())")

    @nn.compact
    def __call__(self, sample: Float[Array, "B H W Cin"], timesteps, encoder_hidden_states: Float[Array, "B M D"], *,
                 added_cond: Optional[Mapping[str, Array]] = None,
                 down_residuals: Optional[Sequence[Array]] = None,
                 mid_residual: Optional[Array] = None,
                 injection: Optional[Injection] = None):
        """Noise prediction.

        Args:
          sample: (B, H, W, in_channels) latents, NHWC.
          timesteps: scalar or (B,) diffusion timesteps (float or int).
          encoder_hidden_states: (B, M, cross_attention_dim) text tokens.
          added_cond: SDXL ``{'text_embeds': (B, D_pool), 'time_ids': (B, 6)}``.
          down_residuals / mid_residual: ControlNet residuals (already scaled), NHWC, added to the
            skip tensors (``conv_in`` output first) and to the mid-block output.
          injection: an :class:`Injection` (PnP capture / overwrite); see ``injection.py``.

        Returns:
          (B, H, W, out_channels) eps prediction; with ``injection.plan.capture`` a pair
          (eps, {site key: tensor}).
        """
        cfg, dt = self.config, self.dtype
        if sample.ndim != 4 or sample.shape[-1] != cfg.in_channels:
            raise InputError(f"UNet sample must be NHWC with {cfg.in_channels} channels, got shape {sample.shape}")
        if encoder_hidden_states.shape[-1] != cfg.cross_attention_dim:
            raise InputError(f"encoder_hidden_states has {encoder_hidden_states.shape[-1]} features; "
                             f"this UNet wants {cfg.cross_attention_dim}")
        B = sample.shape[0]
        if injection is not None:
            self._check_injection(injection)
            injecting = injection.inject_resnets is not None or injection.inject_attentions is not None
            if injecting and B % injection.plan.n_streams:
                raise ConfigError(f"injection: batch {B} is not a multiple of n_streams={injection.plan.n_streams}")
        emb = time_and_added_embedding(self, cfg, timesteps, B, added_cond, dt)
        ctx = encoder_hidden_states.astype(dt)
        h = conv2d(cfg.block_out_channels[0], cfg.conv_in_kernel, dtype=dt, name="conv_in")(sample.astype(dt))
        skips, captured = [h], {}
        for i, spec in enumerate(cfg.down_blocks):
            h, res, cap = DownBlock(spec, f"down_blocks.{i}", self.remat, dt, name=f"down_blocks_{i}")(h, emb, ctx, injection)
            skips.extend(res)
            captured.update(cap)
        if down_residuals is not None:
            if len(down_residuals) != len(skips):
                raise InputError(f"down_residuals has {len(down_residuals)} tensors; this UNet has {len(skips)} skips")
            for k, (s, r) in enumerate(zip(skips, down_residuals)):
                if r.ndim != 4 or r.shape[0] != s.shape[0] or r.shape[3] != s.shape[3] or any(
                        a not in (1, b) for a, b in zip(r.shape[1:3], s.shape[1:3])):
                    raise InputError(f"down_residuals[{k}] has shape {r.shape}, skip {k} has {s.shape}")
            skips = [s + r.astype(s.dtype) for s, r in zip(skips, down_residuals)]
        if cfg.mid_block is not None:
            h, cap = MidBlock(cfg.mid_block, "mid_block", self.remat, dt, name="mid_block")(h, emb, ctx, injection)
            captured.update(cap)
        if mid_residual is not None:
            h = h + mid_residual.astype(h.dtype)
        for i, spec in enumerate(cfg.up_blocks):
            n = spec.num_layers
            res, skips = skips[-n:], skips[:-n]
            size = (skips[-1].shape[1], skips[-1].shape[2]) if spec.resample else None
            h, cap = UpBlock(spec, f"up_blocks.{i}", self.remat, dt, name=f"up_blocks_{i}")(
                h, tuple(res), emb, ctx, injection, size)
            captured.update(cap)
        if cfg.norm_num_groups is not None:
            h = activation(cfg.act_fn)(GroupNorm(cfg.norm_num_groups, cfg.norm_eps, dt, name="conv_norm_out")(h))
        out = conv2d(cfg.out_channels, cfg.conv_out_kernel, dtype=dt, name="conv_out")(h)
        if injection is not None and injection.plan.capture:
            return out, captured
        return out

    def init_params(self, key, sample_shape=(1, 8, 8), seq_len: int = 4):
        """Randomly initialised params (tests, benchmarks): sample (B, H, W) + channels from the config."""
        x, t, ctx, added = self.example_inputs(sample_shape, seq_len)
        return self.init(key, x, t, ctx, added_cond=added)["params"]

    def example_inputs(self, sample_shape=(1, 8, 8), seq_len: int = 4):
        """(sample, timesteps, encoder_hidden_states) zeros, plus added_cond via kwargs when needed."""
        cfg = self.config
        B = sample_shape[0]
        x = jnp.zeros(tuple(sample_shape) + (cfg.in_channels,), self.dtype)
        ctx = jnp.zeros((B, seq_len, cfg.cross_attention_dim), self.dtype)
        return x, jnp.zeros((B,), jnp.float32), ctx, self.example_added_cond(B)

    def example_added_cond(self, batch: int):
        cfg = self.config
        if cfg.addition_embed_type != "text_time":
            return None
        n_ids = 6
        d_text = cfg.projection_class_embeddings_input_dim - n_ids * cfg.addition_time_embed_dim
        return {"text_embeds": jnp.zeros((batch, d_text), jnp.float32), "time_ids": jnp.zeros((batch, n_ids), jnp.float32)}
