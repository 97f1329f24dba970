"""CLIP text encoders (Radford et al. 2021) as transformers' ``CLIPTextModel`` and
``CLIPTextModelWithProjection`` compute them, in Flax; SDXL's prompt encoding on top.

Notation: ids (B, S) int token ids (S = 77 for SD/SDXL); h_0 = token_embedding[ids] + position_embedding[0:S];
h_l = layer_l(h_{l-1}) (pre-LayerNorm transformer with causal self-attention, l = 1..L);
last_hidden_state = final_layer_norm(h_L); pooled = last_hidden_state at the EOS position (the config's
``eos_token_id`` rule: when it is 2 — configs written before transformers PR #24773 — the position
of the largest id; otherwise the first position holding ``eos_token_id``); text_embeds =
pooled W_proj (WithProjection only). ``hidden_states`` = (h_0, ..., h_L), L+1 entries, as
transformers returns with ``output_hidden_states=True`` (h_L is *before* the final LayerNorm).

SDXL conditions its UNet on concat(h_{L-1} of CLIP ViT-L, h_{L-1} of OpenCLIP ViT-bigG) along
features and the second encoder's text_embeds (Podell et al. 2023, sec. 2.1; diffusers'
``StableDiffusionXLPipeline.encode_prompt``): ``encode_prompt_sdxl``.

Flax module tree: ``text_model/{embeddings/{token_embedding,position_embedding}, encoder/layers_i/
{self_attn/{q,k,v,out}_proj, layer_norm1, mlp/{fc1,fc2}, layer_norm2}, final_layer_norm}`` and
``text_projection``. Files with and without the ``text_model.`` prefix (transformers 5 drops it
for CLIPTextModel) both load.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import NamedTuple, Optional, Tuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Int

from sculptjax.errors import ConfigError, MissingWeightsError
from sculptjax.io.config_json import read_config_json
from sculptjax.models.layers import Dense, Embed, LayerNorm, activation

__all__ = ["CLIPTextConfig", "CLIPTextEncoder", "CLIPTextOutput", "load_text_encoder", "read_clip_text_config",
           "clip_text_forward"]

_ARCHS = {"CLIPTextModel": False, "CLIPTextModelWithProjection": True}


@dataclasses.dataclass(frozen=True)
class CLIPTextConfig:
    """The fields of a transformers ``CLIPTextConfig`` (its defaults); ``with_projection`` from the
    config's ``architectures``."""

    vocab_size: int = 49408
    hidden_size: int = 512
    intermediate_size: int = 2048
    projection_dim: int = 512
    num_hidden_layers: int = 12
    num_attention_heads: int = 8
    max_position_embeddings: int = 77
    hidden_act: str = "quick_gelu"
    layer_norm_eps: float = 1e-5
    pad_token_id: int = 1
    bos_token_id: int = 49406
    eos_token_id: int = 49407
    with_projection: bool = False

    @classmethod
    def from_dict(cls, d, source: str = "CLIP text config", with_projection: Optional[bool] = None):
        """From ``config.json``; a full CLIPConfig (``text_config`` inside) is accepted too."""
        if "text_config" in d and d.get("model_type") == "clip":
            d = dict(d["text_config"], architectures=d.get("architectures"))
        mt = d.get("model_type", "clip_text_model")
        if mt not in ("clip_text_model", "clip"):
            raise ConfigError(f"{source}: model_type {mt!r} is not a CLIP text model")
        if with_projection is None:
            archs = d.get("architectures") or ["CLIPTextModel"]
            unknown = [a for a in archs if a not in _ARCHS]
            if unknown:
                raise ConfigError(f"{source}: architectures {unknown} are not CLIPTextModel / "
                                  "CLIPTextModelWithProjection")
            with_projection = _ARCHS[archs[0]]
        fields = {f.name: f for f in dataclasses.fields(cls)}
        kw = {"with_projection": bool(with_projection)}
        for k, v in d.items():
            if k in fields and k != "with_projection":
                want = type(fields[k].default)
                if want is float and isinstance(v, int):
                    v = float(v)
                if v is not None and (not isinstance(v, want) or isinstance(v, bool)):
                    raise ConfigError(f"{source}: key {k!r} should be {want.__name__}, got {v!r}")
                if v is not None:
                    kw[k] = v
        cfg = cls(**kw)
        if cfg.hidden_size % cfg.num_attention_heads:
            raise ConfigError(f"{source}: hidden_size {cfg.hidden_size} is not divisible by "
                              f"num_attention_heads {cfg.num_attention_heads}")
        activation(cfg.hidden_act)
        return cfg


class CLIPTextOutput(NamedTuple):
    """last_hidden_state (B, S, D); pooler_output (B, D); hidden_states: L+1 arrays (B, S, D);
    text_embeds (B, P) for CLIPTextModelWithProjection, else None."""

    last_hidden_state: jax.Array
    pooler_output: jax.Array
    hidden_states: Tuple[jax.Array, ...]
    text_embeds: Optional[jax.Array]


class _Attention(nn.Module):
    cfg: CLIPTextConfig
    dtype: jnp.dtype

    @nn.compact
    def __call__(self, x, bias):
        B, S, D = x.shape
        H = self.cfg.num_attention_heads
        d = D // H
        dense = lambda name: Dense(D, dtype=self.dtype, name=name)  # noqa: E731
        q = dense("q_proj")(x).reshape(B, S, H, d)
        k = dense("k_proj")(x).reshape(B, S, H, d)
        v = dense("v_proj")(x).reshape(B, S, H, d)
        # einsum "bqhd,bkhd->bhqk" as the dot_general it lowers to, without its per-call path search
        logits = jax.lax.dot_general(q, k, (((3,), (3,)), ((0, 2), (0, 2))),
                                     preferred_element_type=jnp.float32) * np.float32(d ** -0.5)
        w = jax.nn.softmax(logits + bias, axis=-1).astype(v.dtype)
        o = jnp.einsum("bhqk,bkhd->bqhd", w, v).reshape(B, S, D)
        return dense("out_proj")(o)


class _MLP(nn.Module):
    cfg: CLIPTextConfig
    dtype: jnp.dtype

    @nn.compact
    def __call__(self, x):
        x = Dense(self.cfg.intermediate_size, dtype=self.dtype, name="fc1")(x)
        x = activation(self.cfg.hidden_act)(x)
        return Dense(self.cfg.hidden_size, dtype=self.dtype, name="fc2")(x)


class _Layer(nn.Module):
    cfg: CLIPTextConfig
    dtype: jnp.dtype

    @nn.compact
    def __call__(self, x, bias):
        ln = lambda name: LayerNorm(self.cfg.layer_norm_eps, dtype=self.dtype, name=name)  # noqa: E731
        x = x + _Attention(self.cfg, self.dtype, name="self_attn")(ln("layer_norm1")(x), bias)
        return x + _MLP(self.cfg, self.dtype, name="mlp")(ln("layer_norm2")(x))


class _Encoder(nn.Module):
    cfg: CLIPTextConfig
    dtype: jnp.dtype

    @nn.compact
    def __call__(self, x, bias):
        hs = [x]
        for i in range(self.cfg.num_hidden_layers):
            x = _Layer(self.cfg, self.dtype, name=f"layers_{i}")(x, bias)
            hs.append(x)
        return hs


class _Embeddings(nn.Module):
    cfg: CLIPTextConfig
    dtype: jnp.dtype

    @nn.compact
    def __call__(self, ids):
        tok = Embed(self.cfg.vocab_size, self.cfg.hidden_size, dtype=self.dtype, name="token_embedding")(ids)
        pos = Embed(self.cfg.max_position_embeddings, self.cfg.hidden_size, dtype=self.dtype,
                    name="position_embedding")(jnp.arange(ids.shape[1])[None])
        return tok + pos


class _TextTransformer(nn.Module):
    cfg: CLIPTextConfig
    dtype: jnp.dtype

    @nn.compact
    def __call__(self, ids, attention_mask):
        S = ids.shape[1]
        neg = jnp.float32(jnp.finfo(jnp.float32).min)
        causal = jnp.tril(jnp.ones((S, S), bool))[None, None]
        if attention_mask is not None:
            causal = causal & (attention_mask[:, None, None, :] > 0)
        bias = jnp.where(causal, jnp.float32(0.0), neg)
        h = _Embeddings(self.cfg, self.dtype, name="embeddings")(ids)
        hs = _Encoder(self.cfg, self.dtype, name="encoder")(h, bias)
        last = LayerNorm(self.cfg.layer_norm_eps, dtype=self.dtype, name="final_layer_norm")(hs[-1])
        if self.cfg.eos_token_id == 2:
            pos = jnp.argmax(ids, axis=-1)
        else:
            pos = jnp.argmax((ids == self.cfg.eos_token_id).astype(jnp.int32), axis=-1)
        pooled = last[jnp.arange(ids.shape[0]), pos]
        return last, pooled, tuple(hs)


class CLIPTextEncoder(nn.Module):
    """CLIPTextModel / CLIPTextModelWithProjection: ids (B, S) int -> CLIPTextOutput.

    ``attention_mask`` (B, S), 1 = attend (optional; SD/SDXL pipelines pass none), combined with
    the causal mask as transformers does.
    """

    cfg: CLIPTextConfig
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, ids: Int[Array, "B S"], attention_mask: Optional[Int[Array, "B S"]] = None) -> CLIPTextOutput:
        last, pooled, hs = _TextTransformer(self.cfg, self.dtype, name="text_model")(ids, attention_mask)
        embeds = None
        if self.cfg.with_projection:
            embeds = Dense(self.cfg.projection_dim, use_bias=False, dtype=self.dtype,
                           name="text_projection")(pooled)
        return CLIPTextOutput(last, pooled, hs, embeds)


def clip_text_forward(module: CLIPTextEncoder, params, ids, attention_mask=None) -> CLIPTextOutput:
    """``module.apply`` with a check of the sequence length against the position table."""
    ids = jnp.asarray(ids)
    if ids.ndim != 2 or ids.shape[1] > module.cfg.max_position_embeddings:
        raise ConfigError(f"CLIP text: ids must be (B, S) with S <= {module.cfg.max_position_embeddings}, "
                          f"got {ids.shape}; tokenize with truncation")
    return module.apply({"params": params}, ids, attention_mask)


def read_clip_text_config(folder, with_projection: Optional[bool] = None) -> CLIPTextConfig:
    p = Path(folder) / "config.json"
    if not p.is_file():
        raise MissingWeightsError(f"{folder} has no config.json: not a transformers CLIP text encoder folder")
    return CLIPTextConfig.from_dict(read_config_json(p, "CLIP text config"), source=str(p),
                                    with_projection=with_projection)


def _key_map(k: str) -> Optional[str]:
    """Accept both on-disk forms: with/without ``text_model.``; drop the ``position_ids`` buffer."""
    if k.endswith("position_ids"):
        return None
    if k.startswith("text_model.") or k.startswith("text_projection."):
        return k
    return "text_model." + k


def load_text_encoder(path, dtype=jnp.float32, *, subfolder: str = "text_encoder", variant: Optional[str] = None,
                      allow_pickle: bool = False, with_projection: Optional[bool] = None):
    """Load a transformers CLIP text encoder folder (or a pipeline's ``subfolder``, or a cached repo id).

    -> (CLIPTextEncoder, params). Whether it has the projection comes from ``architectures`` in
    config.json unless ``with_projection`` says. Missing/unexpected/mis-shaped keys, a pickle
    file or a folder without config.json raise a sculptjax error naming it.
    """
    from sculptjax.models.convert import init_template, torch_to_flax
    from sculptjax.models.load_unet import find_component_dir, read_diffusers_weights

    from sculptjax.precision import param_dtype_of

    dtype = param_dtype_of(dtype)
    folder = find_component_dir(path, subfolder)
    cfg = read_clip_text_config(folder, with_projection)
    module = CLIPTextEncoder(cfg, dtype=dtype)
    template = init_template(module, jax.ShapeDtypeStruct((1, 2), jnp.int32))
    sd, file = read_diffusers_weights(folder, variant=variant, allow_pickle=allow_pickle)
    return module, torch_to_flax(sd, template, file=file, key_map=_key_map, dtype=dtype)
