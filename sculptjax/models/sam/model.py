"""Segment Anything (Kirillov et al. 2023) as one Flax module mirroring transformers' ``SamModel``.

``image_embeddings(pixels)`` runs the image encoder once per image; ``decode(embedding, ...)``
runs the prompt encoder and the mask decoder for any number of prompts against that embedding,
so an interactive session pays the encoder once (``sculptjax.models.sam.predict`` jits the two
separately). Coordinates here are pixels of the model's padded S x S input (x = column);
``sculptjax.models.sam.processing`` maps them from and back to the photo.
"""

from __future__ import annotations

from typing import Optional, Tuple

import flax.linen as nn
from jaxtyping import Array, Float, Int

from sculptjax.models.sam.config import SamConfig
from sculptjax.models.sam.image_encoder import SamVisionEncoder
from sculptjax.models.sam.mask_decoder import SamMaskDecoder
from sculptjax.models.sam.prompt_encoder import SamPositionalEmbedding, SamPromptEncoder, image_positional_embedding

__all__ = ["SamModel"]


class SamModel(nn.Module):
    """Image encoder + prompt encoder + mask decoder; the tree follows transformers' names."""

    cfg: SamConfig

    def setup(self):
        c = self.cfg
        self.shared_image_embedding = SamPositionalEmbedding(c.vision.num_pos_feats)
        self.vision_encoder = SamVisionEncoder(c.vision)
        self.prompt_encoder = SamPromptEncoder(c.prompt)
        self.mask_decoder = SamMaskDecoder(c.decoder)

    def image_embeddings(self, pixels: Float[Array, "B S S 3"]) -> Float[Array, "B g g C"]:
        """Normalised, padded pixels -> image embeddings (the encoder's neck output)."""
        return self.vision_encoder(pixels)

    def decode(self, embedding: Float[Array, "g g C"], points: Optional[Float[Array, "P n 2"]] = None,
               labels: Optional[Int[Array, "P n"]] = None, boxes: Optional[Float[Array, "P 4"]] = None,
               mask: Optional[Float[Array, "P M M"]] = None,
               multimask: bool = True) -> Tuple[Float[Array, "P K h w"], Float[Array, "P K"]]:
        """One image's embedding and P prompt sets -> low-resolution mask logits and predicted IoU.

        points (P, n, 2) with labels (P, n) (1 object, 0 background, -1 not a point, -10 pad),
        boxes (P, 4) (x0, y0, x1, y1), mask (P, 4g, 4g) logits of an earlier prediction, all in the
        model's input frame. Returns (P, K, 4g, 4g) logits and (P, K) IoU, K = 3 with
        ``multimask`` else 1.
        """
        gaussian = self.shared_image_embedding()
        sparse, dense = self.prompt_encoder(gaussian, points, labels, boxes, mask)
        pe = image_positional_embedding(gaussian, self.cfg.prompt.embedding_size)
        return self.mask_decoder(embedding, pe, sparse, dense, multimask)

    def __call__(self, pixels: Float[Array, "1 S S 3"], points=None, labels=None, boxes=None, mask=None,
                 multimask: bool = True):
        """Encoder and decoder in one call (one image): what ``init`` traces to build the tree."""
        return self.decode(self.image_embeddings(pixels)[0], points, labels, boxes, mask, multimask)
