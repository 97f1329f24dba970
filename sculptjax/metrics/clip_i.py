"""CLIP-I (DreamBooth, Ruiz et al. 2023): cosine similarity of CLIP ViT-B/32 image embeddings.

score(a, b) = cos(g(a), g(b)), g = visual projection of the pooled CLS token of
``openai/clip-vit-base-patch32`` (CLIPVisionModelWithProjection), with CLIPImageProcessor's
preprocessing (short side 224 bicubic, centre crop 224, CLIP mean/std).
"""

from __future__ import annotations

from typing import Union

import numpy as np

from sculptjax.metrics.handles import embed_batch, resolve
from sculptjax.metrics.pairs import cosine_similarity, pair_lists, prepare

__all__ = ["clip_i_score"]


def clip_i_score(a, b, model=None, *, background: str = "white", batch_size: int = 16) -> Union[float, np.ndarray]:
    """CLIP image-image similarity of pairs; arguments and result as :func:`dino_score`.

    model: a ``load_clip_vision`` pair, a folder / repo id (a CLIPVisionModelWithProjection or full
    CLIP folder), or None for ``openai/clip-vit-base-patch32`` in the local Hugging Face cache.
    """
    la, lb, single = pair_lists(a, b)
    m = resolve(model, "clip", background)
    # Each side in its own batches, so that swapping a and b swaps the embeddings bit for bit.
    ea = embed_batch(m, prepare(la, m.spec), batch_size)
    eb = embed_batch(m, prepare(lb, m.spec), batch_size)
    s = cosine_similarity(ea, eb)
    return float(s[0]) if single else s
