"""CLIP vision tower + projection as a Flax module mirroring ``CLIPVisionModelWithProjection``.

Notation: B batch, P patch size, N patch tokens (+1 class token), D hidden size, K projection dim.

Radford et al. 2021 (CLIP), image encoder: z_0 = LN_pre([x_cls; x_p E] + E_pos), pre-norm
transformer blocks (quick-GELU MLP), e = W_proj LN_post(z_L[:, 0]). CLIP-I (used by DreamBooth and
Image Sculpting) is the cosine similarity of two such ``e``.

Used by the metrics (CLIP-I) and by Zero-1-to-3's image conditioning. The module tree mirrors the
on-disk transformers names (``vision_model.encoder.layers.0.self_attn.q_proj``,
``visual_projection``). :func:`load_clip_vision` reads a ``CLIPVisionModelWithProjection`` folder
or a full ``CLIPModel`` folder (e.g. ``openai/clip-vit-base-patch32``), whose text tower it skips.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import flax.linen as nn
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.errors import ConfigError
from sculptjax.models.attention import scaled_dot_product_attention
from sculptjax.models.layers import Conv, Dense, Embed, LayerNorm, StoredParams
from sculptjax.models.vit import DenseParams, activation, fused_dense, interpolate_pos_embed

__all__ = ["CLIPVisionConfig", "CLIPVisionModelWithProjection", "load_clip_vision"]


@dataclasses.dataclass(frozen=True)
class CLIPVisionConfig:
    """The fields of transformers' ``CLIPVisionConfig`` the forward pass needs (defaults: ViT-B/32)."""

    hidden_size: int = 768
    intermediate_size: int = 3072
    projection_dim: int = 512
    num_hidden_layers: int = 12
    num_attention_heads: int = 12
    num_channels: int = 3
    image_size: int = 224
    patch_size: int = 32
    hidden_act: str = "quick_gelu"
    layer_norm_eps: float = 1e-5

    @classmethod
    def from_dict(cls, d: dict) -> "CLIPVisionConfig":
        """From a ``config.json`` dict: a vision config, or a full CLIP config (its ``vision_config``)."""
        if d.get("model_type") == "clip":
            proj = d.get("projection_dim")
            d = dict(d.get("vision_config") or {})
            if proj is not None:
                d.setdefault("projection_dim", proj)
        kw = {f.name: d[f.name] for f in dataclasses.fields(cls) if f.name in d}
        return cls(**kw)


class _CLIPAttention(nn.Module):
    cfg: CLIPVisionConfig

    @nn.compact
    def __call__(self, x: Float[Array, "B T D"]) -> Float[Array, "B T D"]:
        b, t, d = x.shape
        e = self.cfg.num_attention_heads
        dh = d // e
        projs = [DenseParams(d, name=n)(d) for n in ("q_proj", "k_proj", "v_proj")]
        q, k, v = (y.reshape(b, t, e, dh) for y in fused_dense(x, projs))
        return Dense(d, name="out_proj")(scaled_dot_product_attention(q, k, v).reshape(b, t, d))


class _CLIPMLP(nn.Module):
    cfg: CLIPVisionConfig

    @nn.compact
    def __call__(self, x):
        h = activation(self.cfg.hidden_act)(Dense(self.cfg.intermediate_size, name="fc1")(x))
        return Dense(self.cfg.hidden_size, name="fc2")(h)


class CLIPEncoderLayer(nn.Module):
    """x + attn(LN1 x), then + MLP(LN2 x)."""

    cfg: CLIPVisionConfig

    @nn.compact
    def __call__(self, x: Float[Array, "B T D"]) -> Float[Array, "B T D"]:
        eps = self.cfg.layer_norm_eps
        x = x + _CLIPAttention(self.cfg, name="self_attn")(
            LayerNorm(eps, dtype=None, name="layer_norm1")(x))
        return x + _CLIPMLP(self.cfg, name="mlp")(
            LayerNorm(eps, dtype=None, name="layer_norm2")(x))


class _CLIPEmbeddings(StoredParams, nn.Module):
    cfg: CLIPVisionConfig

    @nn.compact
    def __call__(self, pixels):
        c = self.cfg
        p = c.patch_size
        n = (c.image_size // p) ** 2
        cls = self.param("class_embedding", nn.initializers.normal(0.02), (c.hidden_size,))
        pos = Embed(n + 1, c.hidden_size, name="position_embedding").embedding
        x = Conv(c.hidden_size, (p, p), strides=(p, p), padding="VALID", use_bias=False,
                 name="patch_embedding")(pixels)
        b, h, w, d = x.shape
        x = x.reshape(b, h * w, d)
        x = jnp.concatenate([jnp.broadcast_to(cls.astype(x.dtype), (b, 1, d)), x], axis=1)
        return x + interpolate_pos_embed(pos[None], (h, w)).astype(x.dtype)


class _CLIPEncoder(nn.Module):
    cfg: CLIPVisionConfig

    @nn.compact
    def __call__(self, x):
        for i in range(self.cfg.num_hidden_layers):
            x = CLIPEncoderLayer(self.cfg, name=f"layers_{i}")(x)
        return x


class _CLIPVisionTransformer(nn.Module):
    cfg: CLIPVisionConfig

    @nn.compact
    def __call__(self, pixels):
        eps = self.cfg.layer_norm_eps
        x = _CLIPEmbeddings(self.cfg, name="embeddings")(pixels)
        x = LayerNorm(eps, dtype=None, name="pre_layrnorm")(x)
        x = _CLIPEncoder(self.cfg, name="encoder")(x)
        pooled = LayerNorm(eps, dtype=None, name="post_layernorm")(x[:, 0])
        return x, pooled


class CLIPVisionModelWithProjection(nn.Module):
    """pixels (CLIP-normalised, NHWC) -> ``(image_embeds (B, K), last_hidden_state (B, 1+N, D))``.

    Grids other than the trained one get bicubically interpolated position embeddings (as
    transformers' ``interpolate_pos_encoding=True``).
    """

    cfg: CLIPVisionConfig

    @nn.compact
    def __call__(self, pixels: Float[Array, "B H W C"]):
        hidden, pooled = _CLIPVisionTransformer(self.cfg, name="vision_model")(pixels)
        embeds = Dense(self.cfg.projection_dim, use_bias=False, name="visual_projection")(pooled)
        return embeds, hidden

    def embed(self, params, pixels: Float[Array, "B H W C"]) -> Float[Array, "B K"]:
        """The projected image embedding (unnormalised, as transformers' ``image_embeds``)."""
        return self.apply({"params": params}, pixels)[0]


_VISION_PARTS = ("embeddings.", "pre_layrnorm.", "encoder.", "post_layernorm.")


def _clip_key(key: str) -> Optional[str]:
    """Normalise a CLIP key: keep the vision tower + projection, drop the text tower and buffers."""
    if key.startswith(("text_model.", "text_projection.", "logit_scale")) or key.endswith("position_ids"):
        return None
    if key.startswith(_VISION_PARTS):
        return "vision_model." + key
    return key


def load_clip_vision(path="openai/clip-vit-base-patch32", *, dtype=jnp.float32, allow_pickle: bool = False,
                     variant: Optional[str] = None):
    """Load a CLIP vision tower with projection -> ``(CLIPVisionModelWithProjection, params)``.

    ``path``: a transformers folder (``clip_vision_model`` or full ``clip``) or a cached repo id.
    ``allow_pickle``: also read a ``pytorch_model.bin`` (torch ``weights_only=True``) when the folder
    has no safetensors; ``variant='fp16'`` reads ``model.fp16.safetensors``. ``dtype``: a dtype or a
    precision name. Raises MissingWeightsError (layout + repo id) or WeightsError (wrong model type,
    bad keys).
    """
    from sculptjax.models.vision_loading import convert_state_dict, load_hf_folder

    cfg_dict, sd, where = load_hf_folder(path, "openai/clip-vit-base-patch32", ("clip_vision_model", "clip"),
                                         "CLIPVisionModelWithProjection", allow_pickle=allow_pickle,
                                         variant=variant)
    cfg = CLIPVisionConfig.from_dict(cfg_dict)
    if cfg.hidden_size % cfg.num_attention_heads:
        raise ConfigError(f"{where}: hidden_size {cfg.hidden_size} is not a multiple of "
                          f"num_attention_heads {cfg.num_attention_heads}")
    module = CLIPVisionModelWithProjection(cfg)
    params = convert_state_dict(module, sd, (1, cfg.image_size, cfg.image_size, cfg.num_channels), where,
                                key_map=_clip_key, dtype=dtype)
    return module, params

