"""SAM's pre- and post-processing, as transformers' ``SamProcessor`` does it.

Notation: H x W the photo, h x w = round(H s), round(W s) with s = L / max(H, W) (L the longest
edge, 1024), S_h x S_w the padded model input (1024 x 1024), g the embedding grid (64).

Pre: resize the photo to h x w (bilinear; antialiased when shrinking, as the PIL and torchvision
backends), normalise with the ImageNet mean and std, zero-pad bottom/right to S_h x S_w; prompt
coordinates are scaled by (w / W, h / H). Post: the (4g)^2 mask logits are upsampled bilinearly
(torch ``F.interpolate``, ``align_corners=False``, no antialiasing) to S_h x S_w, cropped to
h x w, resized to H x W the same way and thresholded at 0 (``mask_threshold``).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Tuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from sculptjax.errors import WeightsError
from sculptjax.models.vit import resize_torch

__all__ = ["SamProcessorConfig", "resized_size", "preprocess_image", "scale_coordinates", "postprocess_masks"]


@dataclasses.dataclass(frozen=True)
class SamProcessorConfig:
    """The image processor fields SAM's inference uses (defaults: ``facebook/sam-vit-*``)."""

    longest_edge: int = 1024
    pad_size: Tuple[int, int] = (1024, 1024)
    image_mean: Tuple[float, float, float] = (0.485, 0.456, 0.406)
    image_std: Tuple[float, float, float] = (0.229, 0.224, 0.225)
    do_normalize: bool = True
    mask_threshold: float = 0.0

    @classmethod
    def from_dict(cls, d: dict) -> "SamProcessorConfig":
        """From the image processor's JSON dict (unknown keys ignored)."""
        kw = {}
        if "size" in d:
            kw["longest_edge"] = int(d["size"]["longest_edge"])
        if "pad_size" in d:
            kw["pad_size"] = (int(d["pad_size"]["height"]), int(d["pad_size"]["width"]))
        for k in ("image_mean", "image_std"):
            if k in d:
                kw[k] = tuple(float(v) for v in d[k])
        if "do_normalize" in d:
            kw["do_normalize"] = bool(d["do_normalize"])
        return cls(**kw)

    @classmethod
    def from_folder(cls, folder, image_size: int = 1024) -> "SamProcessorConfig":
        """Read ``preprocessor_config.json`` or ``processor_config.json`` (transformers 5) in ``folder``.

        Without either, the defaults scaled to the model's input side ``image_size``.
        """
        folder = Path(folder)
        for name, sub in (("preprocessor_config.json", None), ("processor_config.json", "image_processor")):
            f = folder / name
            if f.is_file():
                try:
                    d = json.loads(f.read_text())
                except ValueError as e:
                    raise WeightsError(f"{f} is not valid JSON: {e}") from None
                d = d.get(sub, d) if sub else d
                try:
                    return cls.from_dict(d)
                except (KeyError, TypeError, ValueError) as e:
                    raise WeightsError(f"{f}: unreadable SAM image processor config ({e!r})") from None
        return cls(longest_edge=image_size, pad_size=(image_size, image_size))


def resized_size(size: Tuple[int, int], longest_edge: int) -> Tuple[int, int]:
    """(H, W) -> (h, w) with the longest side ``longest_edge``, rounded half up (transformers)."""
    h, w = size
    s = longest_edge * 1.0 / max(h, w)
    return int(h * s + 0.5), int(w * s + 0.5)


def preprocess_image(image: Float[Array, "H W 3"], proc: SamProcessorConfig) -> Tuple[Float[Array, "Sh Sw 3"], Tuple[int, int]]:
    """Photo in [0, 1] -> (normalised, padded model input, resized size (h, w))."""
    img = jnp.asarray(image, jnp.float32)
    h, w = resized_size(img.shape[:2], proc.longest_edge)
    if (h, w) != img.shape[:2]:
        img = jax.image.resize(img, (h, w, img.shape[2]), method="linear", antialias=True)
    if proc.do_normalize:
        img = (img - jnp.asarray(proc.image_mean, jnp.float32)) / jnp.asarray(proc.image_std, jnp.float32)
    ph, pw = proc.pad_size
    return jnp.pad(img, ((0, ph - h), (0, pw - w), (0, 0))), (h, w)


def scale_coordinates(xy: np.ndarray, size: Tuple[int, int], resized: Tuple[int, int]) -> np.ndarray:
    """Pixel coordinates (..., 2k) of the photo (x, y pairs) -> those of the resized input."""
    xy = np.asarray(xy, np.float64).copy()
    shape = xy.shape
    xy = xy.reshape(-1, 2)
    xy[:, 0] *= resized[1] / size[1]
    xy[:, 1] *= resized[0] / size[0]
    return xy.reshape(shape).astype(np.float32)


def postprocess_masks(masks: Float[Array, "K m m"], size: Tuple[int, int], resized: Tuple[int, int],
                      proc: SamProcessorConfig) -> Float[Array, "K H W"]:
    """Low-resolution mask logits -> logits at the photo's size (threshold them at ``mask_threshold``)."""
    x = jnp.transpose(masks, (1, 2, 0))
    x = resize_torch(x, proc.pad_size, "bilinear")[:resized[0], :resized[1]]
    return jnp.transpose(resize_torch(x, tuple(size), "bilinear"), (2, 0, 1))
