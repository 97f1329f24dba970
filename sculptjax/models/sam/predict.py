"""Prompted prediction with a loaded SAM: embed a photo once, decode any number of prompts.

``embed_image`` runs the jitted image encoder on the preprocessed photo; ``predict_masks`` runs
the jitted prompt encoder + mask decoder on that embedding and returns full-size mask logits and
the predicted IoU of each multimask output. Prompts are pixel coordinates of the photo
(x = column, y = row; ``sculptjax.models.sam.processing`` scales them to the model's input).
"""

from __future__ import annotations

import functools
from typing import NamedTuple, Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from sculptjax.errors import InputError
from sculptjax.precision import floating_dtype, to_float32
from sculptjax.models.sam.load import Sam
from sculptjax.models.sam.model import SamModel
from sculptjax.models.sam.processing import postprocess_masks, preprocess_image, scale_coordinates

__all__ = ["SamImageEmbedding", "embed_image", "predict_masks"]


class SamImageEmbedding(NamedTuple):
    """A photo's image embedding (g, g, C) with its size (H, W) and resized size (h, w)."""

    embedding: Float[Array, "g g C"]
    size: Tuple[int, int]
    resized: Tuple[int, int]


@functools.partial(jax.jit, static_argnames=("module",))
def _encode(module: SamModel, params, pixels):
    # the encoder computes in its parameters' dtype (the precision it was loaded in)
    x = pixels[None].astype(floating_dtype(params))
    return module.apply({"params": params}, x, method=SamModel.image_embeddings)[0]


@functools.partial(jax.jit, static_argnames=("module", "multimask"))
def _decode(module: SamModel, params, embedding, points, labels, boxes, mask, multimask):
    # the small prompt encoder and mask decoder run in float32 (their weights as loaded, widened):
    # the logits are thresholded at 0. Only their weights are read, so only they are cast.
    low, iou = module.apply({"params": to_float32(params)}, to_float32(embedding), points, labels, boxes, mask,
                            multimask, method=SamModel.decode)
    return to_float32(low), to_float32(iou)


def embed_image(sam: Sam, image: Float[Array, "H W 3"]) -> SamImageEmbedding:
    """(H, W, 3) photo in [0, 1] -> its :class:`SamImageEmbedding` (the image encoder, jitted)."""
    img = np.asarray(image, np.float32)
    if img.ndim != 3 or img.shape[2] != 3:
        raise InputError(f"SAM needs an (H, W, 3) RGB image, got shape {img.shape}")
    pixels, resized = preprocess_image(img, sam.processor)
    return SamImageEmbedding(_encode(sam.module, sam.params, pixels), tuple(img.shape[:2]), resized)


def _numbers(v) -> str:
    """(1.0, 2.5) -> '(1, 2.5)': plain numbers for a message, not numpy reprs."""
    return "(" + ", ".join(f"{float(x):g}" for x in v) + ")"


def _check_prompts(points, labels, box, size):
    H, W = size
    if points is not None:
        pts = np.asarray(points, np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
            raise InputError(f"points must be an (n, 2) array of (x, y) pixel coordinates, got shape {pts.shape}")
        lab = np.ones(len(pts), np.int32) if labels is None else np.asarray(labels, np.int32).reshape(-1)
        if lab.shape != (len(pts),) or not np.isin(lab, (0, 1)).all():
            raise InputError(f"labels must be one 0 (background) or 1 (object) per point, got {labels!r}")
        if not np.isfinite(pts).all():
            raise InputError(f"points must be finite pixel coordinates, got {', '.join(_numbers(p) for p in pts)}")
        bad = [_numbers(p) for p in pts if not (0 <= p[0] < W and 0 <= p[1] < H)]
        if bad:
            raise InputError(f"point(s) {', '.join(bad)} lie outside the {W}x{H} image (x in [0, {W}), y in [0, {H}))")
        points, labels = pts, lab
    elif labels is not None:
        raise InputError("labels were given without points")
    if box is not None:
        b = np.asarray(box, np.float64).reshape(-1)
        if b.shape != (4,):
            raise InputError(f"box must be (x0, y0, x1, y1), got {box!r}")
        if not np.isfinite(b).all():
            raise InputError(f"box {_numbers(b)} must be finite pixel coordinates")
        x0, y0, x1, y1 = b
        if x1 < x0 or y1 < y0:
            raise InputError(f"box {_numbers(b)} has x1 < x0 or y1 < y0: give (x0, y0, x1, y1) with x0 <= x1, y0 <= y1")
        if x0 < 0 or y0 < 0 or x1 > W or y1 > H:
            raise InputError(f"box {_numbers(b)} reaches outside the {W}x{H} image")
        box = b
    if points is None and box is None:
        raise InputError("SAM needs a prompt: points (with labels) and/or a box")
    return points, labels, box


def predict_masks(sam: Sam, emb: SamImageEmbedding, points=None, labels=None, box=None,
                  mask_input: Optional[Float[Array, "m m"]] = None,
                  multimask: bool = True) -> Tuple[Float[Array, "K H W"], Float[Array, "K"]]:
    """Prompts on the photo -> (mask logits at the photo's size (K, H, W), predicted IoU (K,)).

    points (n, 2) (x, y) pixel coordinates with labels (n,) (1 object, 0 background; default all
    1), box (x0, y0, x1, y1); mask_input: low-resolution logits (4g, 4g) in the model's frame,
    e.g. an earlier prediction's, to refine. K = 3 with ``multimask`` else 1. Threshold the logits at
    ``sam.processor.mask_threshold`` (0) for the masks. Raises InputError for a prompt outside
    the image, a box with x1 < x0 or y1 < y0, or no prompt at all.
    """
    points, labels, box = _check_prompts(points, labels, box, emb.size)
    # batched on the host: indexing a device array would compile a program per prompt shape
    pts = None if points is None else jnp.asarray(scale_coordinates(points, emb.size, emb.resized)[None])
    lab = None if labels is None else jnp.asarray(np.asarray(labels, np.int32)[None])
    bx = None if box is None else jnp.asarray(scale_coordinates(box, emb.size, emb.resized)[None])
    mask = None
    if mask_input is not None:
        m = 4 * sam.module.cfg.prompt.embedding_size
        mask = jnp.asarray(mask_input, jnp.float32)
        if mask.shape != (m, m):
            raise InputError(f"mask_input must be ({m}, {m}) low-resolution logits, got shape {mask.shape}")
        mask = mask[None]
    low, iou = _decode(sam.module, sam.params, emb.embedding, pts, lab, bx, mask, multimask)
    return _postprocess(low, iou, tuple(emb.size), tuple(emb.resized), sam.processor)


@functools.partial(jax.jit, static_argnames=("size", "resized", "proc"))
def _postprocess(low, iou, size, resized, proc):
    # one compiled program per photo size: the resizes op by op would compile several each
    return postprocess_masks(low[0], size, resized, proc), iou[0]
