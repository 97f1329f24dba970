"""SAM's prompt encoder: points with labels and boxes -> sparse tokens, a mask -> a dense embedding.

Notation: S the model's input side (1024), g the embedding grid (64), C the prompt width (256),
F = C / 2 random Fourier features, G (2, F) their Gaussian matrix (shared with the image-wide
positional embedding), P prompt sets decoded side by side, n points per set.

Kirillov et al. 2023 §3 and appendix A: a position in pixels of the padded S x S input is encoded
as pe(u) = [sin 2pi (2u - 1) G, cos 2pi (2u - 1) G] with u = (x + 0.5, y + 0.5) / S (Tancik et al.
2020); a point adds a learned embedding of its label (1 foreground, 0 background), label -1
("not a point", the pad appended when there is no box) replaces pe by a learned embedding, label -10
(padding) gives zeros; a box is its two corners plus learned corner embeddings. A mask prompt
(logits at 4g x 4g) goes through two stride-2 convs (LN, GELU) and a 1x1 conv to (g, g, C);
without one, a learned "no mask" vector is broadcast. Names mirror transformers' ``SamPromptEncoder``.
"""

from __future__ import annotations

import math
from typing import Optional, Tuple

import flax.linen as nn
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from sculptjax.models.layers import Embed, LayerNorm, StoredParams, conv2d
from sculptjax.models.sam.config import SamPromptEncoderConfig
from sculptjax.models.vit import activation

__all__ = ["SamPositionalEmbedding", "SamPromptEncoder", "fourier_embedding", "image_positional_embedding"]


def fourier_embedding(u: Float[Array, "... 2"], gaussian: Float[Array, "2 F"]) -> Float[Array, "... 2F"]:
    """[sin 2pi (2u - 1) G, cos 2pi (2u - 1) G] of coordinates u in [0, 1]^2 (x first)."""
    c = jnp.dot(2 * u - 1, gaussian) * (2 * math.pi)
    return jnp.concatenate([jnp.sin(c), jnp.cos(c)], axis=-1)


def image_positional_embedding(gaussian: Float[Array, "2 F"], g: int) -> Float[Array, "g g 2F"]:
    """The embedding of every cell centre of the g x g grid: u = ((j + 0.5) / g, (i + 0.5) / g)."""
    centres = (jnp.arange(g, dtype=jnp.float32) + 0.5) / g
    u = jnp.stack(jnp.broadcast_arrays(centres[None, :], centres[:, None]), axis=-1)
    return fourier_embedding(u, gaussian)


class SamPositionalEmbedding(StoredParams, nn.Module):
    """Holds G, transformers' ``shared_image_embedding.positional_embedding`` (2, F)."""

    num_pos_feats: int

    @nn.compact
    def __call__(self) -> Float[Array, "2 F"]:
        return self.param("positional_embedding", nn.initializers.normal(1.0), (2, self.num_pos_feats))


class _MaskEmbedding(nn.Module):
    cfg: SamPromptEncoderConfig

    @nn.compact
    def __call__(self, mask: Float[Array, "P 4g 4g 1"]) -> Float[Array, "P g g C"]:
        c = self.cfg
        act = activation(c.hidden_act)
        x = conv2d(c.mask_input_channels // 4, 2, stride=2, padding=0, name="conv1")(mask)
        x = act(LayerNorm(c.layer_norm_eps, dtype=None, name="layer_norm1")(x))
        x = conv2d(c.mask_input_channels, 2, stride=2, padding=0, name="conv2")(x)
        x = act(LayerNorm(c.layer_norm_eps, dtype=None, name="layer_norm2")(x))
        return conv2d(c.hidden_size, 1, name="conv3")(x)


class SamPromptEncoder(nn.Module):
    """Prompts in the S x S input frame -> (sparse (P, T, C), dense (P or 1, g, g, C)).

    ``__call__(gaussian, points, labels, boxes, mask)``: points (P, n, 2) pixel coordinates
    (x = column) with labels (P, n) int32; boxes (P, 4) as (x0, y0, x1, y1); mask (P, 4g, 4g)
    logits. Any of them may be None; T = n (+1 pad point without boxes) + 2 per box.
    """

    cfg: SamPromptEncoderConfig

    def _table(self, name: str, rows: int = 1):
        return Embed(rows, self.cfg.hidden_size, name=name).embedding

    def _points(self, t, gaussian, points, labels, pad: bool):
        s = self.cfg.image_size
        pts = points + 0.5
        if pad:
            pts = jnp.concatenate([pts, jnp.zeros(pts.shape[:-2] + (1, 2), pts.dtype)], axis=-2)
            labels = jnp.concatenate([labels, jnp.full(labels.shape[:-1] + (1,), -1, labels.dtype)], axis=-1)
        pe = fourier_embedding(pts / s, gaussian)
        lab = labels[..., None]
        pe = jnp.where(lab == -1, t["not_a_point_embed"], pe)
        pe = jnp.where(lab != -10, pe, jnp.zeros_like(pe))
        pe = jnp.where(lab == 0, pe + t["point_embed_0"], pe)
        return jnp.where(lab == 1, pe + t["point_embed_1"], pe)

    def _boxes(self, t, gaussian, boxes):
        corners = (boxes + 0.5).reshape(boxes.shape[0], 2, 2) / self.cfg.image_size
        pe = fourier_embedding(corners, gaussian)
        return pe + jnp.stack([t["point_embed_2"], t["point_embed_3"]])

    @nn.compact
    def __call__(self, gaussian: Float[Array, "2 F"], points: Optional[Float[Array, "P n 2"]] = None,
                 labels: Optional[Int[Array, "P n"]] = None, boxes: Optional[Float[Array, "P 4"]] = None,
                 mask: Optional[Float[Array, "P M M"]] = None) -> Tuple[Array, Array]:
        c = self.cfg
        g = c.embedding_size
        t = {n: self._table(n)[0] for n in ("not_a_point_embed", "point_embed_0", "point_embed_1", "point_embed_2",
                                            "point_embed_3", "no_mask_embed")}
        parts = []
        if points is not None:
            parts.append(self._points(t, gaussian, points, labels, pad=boxes is None))
        if boxes is not None:
            parts.append(self._boxes(t, gaussian, boxes))
        p = parts[0].shape[0] if parts else 1
        sparse = jnp.concatenate(parts, axis=1) if parts else jnp.zeros((p, 0, c.hidden_size), jnp.float32)
        if mask is not None:
            dense = _MaskEmbedding(c, name="mask_embed")(mask[..., None])
        else:
            dense = jnp.broadcast_to(t["no_mask_embed"], (1, g, g, c.hidden_size))
        return sparse, dense
