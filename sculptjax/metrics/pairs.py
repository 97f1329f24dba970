"""Pairing images for the two-image metrics: singles, batches, lists of arrays or paths."""

from __future__ import annotations

from typing import List, Tuple

import jax.numpy as jnp
import numpy as np

from sculptjax.errors import InputError
from sculptjax.metrics.preprocess import PreprocessSpec, as_image_list, preprocess

__all__ = ["pair_lists", "prepare", "cosine_similarity"]


def _is_single(x) -> bool:
    if isinstance(x, (str, bytes)) or hasattr(x, "__fspath__"):
        return True
    if hasattr(x, "shape"):
        return len(x.shape) in (2, 3)
    return False


def pair_lists(a, b, names=("a", "b")) -> Tuple[List, List, bool]:
    """-> (list of a-images, list of b-images, whether the call was for one pair)."""
    la, lb = as_image_list(a, names[0]), as_image_list(b, names[1])
    if len(la) != len(lb):
        raise InputError(f"{names[0]} has {len(la)} image(s) but {names[1]} has {len(lb)}: "
                         "the metric compares them pair by pair, give the same number")
    return la, lb, _is_single(a) and _is_single(b)


def prepare(images: List, spec: PreprocessSpec) -> jnp.ndarray:
    """Preprocess a list of images (any sizes / paths) into one (N, h, w, 3) array."""
    return jnp.stack([preprocess(im, spec) for im in images])


def cosine_similarity(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Row-wise cos(u_i, v_i) in float64 (symmetric by construction), clipped to [-1, 1]."""
    u = np.asarray(u, np.float64)
    v = np.asarray(v, np.float64)
    nu = np.linalg.norm(u, axis=-1)
    nv = np.linalg.norm(v, axis=-1)
    if np.any(nu == 0) or np.any(nv == 0):
        raise InputError("an image embedding is all zeros; its cosine similarity is undefined")
    return np.clip(np.sum(u * v, axis=-1) / (nu * nv), -1.0, 1.0)
