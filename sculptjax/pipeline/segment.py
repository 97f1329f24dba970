"""A classical object mask for photos with a clean background (no network needed).

The background colour is the median of the image border; pixels whose colour distance to it is
above an Otsu threshold are foreground; the largest connected component is kept and its holes
filled. For cluttered backgrounds give a mask (or an RGBA image) instead.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from skimage.filters import threshold_otsu

from sculptjax.errors import InputError

__all__ = ["segment_clean_background"]


def segment_clean_background(image: np.ndarray, border: int = 4, min_fraction: float = 0.002) -> np.ndarray:
    """(H, W, 3) image in [0, 1] -> (H, W) float32 mask of the object on a clean background."""
    img = np.asarray(image, np.float32)
    if img.ndim != 3 or img.shape[2] != 3:
        raise InputError(f"segmentation needs an (H, W, 3) image, got {img.shape}")
    H, W = img.shape[:2]
    b = max(1, min(border, H // 4, W // 4))
    ring = np.concatenate([img[:b].reshape(-1, 3), img[-b:].reshape(-1, 3),
                           img[:, :b].reshape(-1, 3), img[:, -b:].reshape(-1, 3)])
    bg = np.median(ring, 0)
    dist = np.linalg.norm(img - bg, axis=-1)
    if float(dist.max() - dist.min()) < 1e-3:
        raise InputError("the image is uniform: no object to segment; provide --mask")
    fg = dist > max(threshold_otsu(dist), 0.05)
    fg = ndimage.binary_opening(fg, iterations=1)
    labels, n = ndimage.label(fg)
    if n == 0:
        raise InputError("no object found against the background; provide --mask")
    sizes = ndimage.sum(fg, labels, range(1, n + 1))
    keep = labels == (1 + int(np.argmax(sizes)))
    if keep.mean() < min_fraction:
        raise InputError(f"the object found covers only {keep.mean():.2%} of the image; provide --mask")
    return ndimage.binary_fill_holes(keep).astype(np.float32)
