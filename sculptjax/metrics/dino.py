"""DINO score (DreamBooth, Ruiz et al. 2023, Sec. 4.1): cosine similarity of DINO ViT-S/16 CLS embeddings.

score(a, b) = <f(a), f(b)> / (|f(a)| |f(b)|), f = CLS token of the final LayerNorm of
``facebook/dino-vits16``, with DreamBooth's preprocessing (short side 256 bicubic, centre crop
224, ImageNet mean/std). Image Sculpting reports it between the input and the edited image.
"""

from __future__ import annotations

from typing import Union

import numpy as np

from sculptjax.metrics.handles import embed_batch, resolve
from sculptjax.metrics.pairs import cosine_similarity, pair_lists, prepare

__all__ = ["dino_score"]


def dino_score(a, b, model=None, *, background: str = "white", batch_size: int = 16) -> Union[float, np.ndarray]:
    """DINO similarity of image pairs.

    a, b: one image each (HxW[xC] uint8 or float in [0, 1], or a path), or equally long batches
      (B, H, W, C) / lists of images of any sizes.
    model: a ``load_dino`` pair, a folder / repo id, or None for ``facebook/dino-vits16`` in the
      local Hugging Face cache.
    Returns a float for one pair, else a (B,) float64 array, each in [-1, 1] (1: same embedding).
    """
    la, lb, single = pair_lists(a, b)
    m = resolve(model, "dino", background)
    # Each side in its own batches, so that swapping a and b swaps the embeddings bit for bit.
    ea = embed_batch(m, prepare(la, m.spec), batch_size)
    eb = embed_batch(m, prepare(lb, m.spec), batch_size)
    s = cosine_similarity(ea, eb)
    return float(s[0]) if single else s
