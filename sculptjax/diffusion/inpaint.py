"""Classical background inpainting: fill the object's area before the blend-in.

The paper removes the object from the photo and fills the hole (the official code uses
Inpaint-Anything / LaMa or an SDXL inpainting model). With no weights on the machine the built-in
default is a classical method: skimage's biharmonic inpainting (smooth, no texture) or, where
OpenCV is installed, Telea's fast-marching method. The hole is the object mask dilated by
``dilation`` pixels (default: the official 41-pixel square), so the object's halo goes too.

Shapes: image (H, W, 3) float32 in [0, 1]; mask (H, W), nonzero on the object.
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Float

from sculptjax.errors import InputError

__all__ = ["inpaint_background", "INPAINT_METHODS"]

INPAINT_METHODS = ("biharmonic", "telea")


def _dilate_np(mask: np.ndarray, k: int) -> np.ndarray:
    from scipy.ndimage import maximum_filter

    if k <= 1:
        return mask
    return maximum_filter(mask.astype(np.float32), size=(k, k), mode="constant", cval=0.0) > 0.5


def inpaint_background(image: Float[np.ndarray, "H W 3"], mask: Float[np.ndarray, "H W"], *,
                       method: str = "biharmonic", dilation: int = 41) -> Float[np.ndarray, "H W 3"]:
    """Fill the (dilated) masked region of ``image`` from its surroundings; returns (H, W, 3) float32.

    Pixels outside the dilated mask are returned unchanged (bit for bit).
    """
    img = np.asarray(image, np.float32)
    m = np.asarray(mask)
    if img.ndim != 3 or img.shape[-1] != 3:
        raise InputError(f"inpaint_background expects an (H, W, 3) image, got shape {img.shape}")
    if m.shape != img.shape[:2]:
        raise InputError(f"mask shape {m.shape} does not match image shape {img.shape[:2]}")
    if method not in INPAINT_METHODS:
        raise InputError(f"unknown inpainting method {method!r}; choose one of {INPAINT_METHODS}")
    hole = _dilate_np(m.astype(np.float32) > 0.5, int(dilation))
    if not hole.any():
        return img.copy()
    if hole.all():
        raise InputError("the dilated object mask covers the whole image: nothing to inpaint from")
    if method == "biharmonic":
        from skimage.restoration import inpaint_biharmonic

        out = inpaint_biharmonic(img.astype(np.float64), hole, channel_axis=-1).astype(np.float32)
    else:
        try:
            import cv2
        except ImportError:
            raise InputError("method='telea' needs OpenCV (pip install opencv-python-headless); "
                             "or use method='biharmonic'") from None
        u8 = np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)
        out = cv2.inpaint(u8, hole.astype(np.uint8), 5, cv2.INPAINT_TELEA).astype(np.float32) / 255.0
    out = np.clip(out, 0.0, 1.0)
    return np.where(hole[..., None], out, img).astype(np.float32)
