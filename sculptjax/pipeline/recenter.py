"""Recentring as the official code does it, recorded as a camera transform.

The official ``move_to_center.py`` shifts the object's bounding-box centre to the image centre,
then, if the object covers less than ``min_area`` of the image, scales it about the centre by
``s = min(sqrt(min_area / area), H / bbox_h, W / bbox_w)``. With ``t`` the shift and ``c`` the image
centre, a recentred pixel x2 and an original pixel x0 relate by ``x2 = c + s (x0 + t - c)``.

A reference camera with focal f and principal point c that sees the object in the recentred frame
therefore sees it in the original photo with focal ``f / s`` and principal point ``c - t``:
``photo_camera`` returns that camera, so the edited object is composited back by camera geometry
rather than by warping images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image

from sculptjax.core import Camera
from sculptjax.errors import InputError

__all__ = ["Recenter", "recenter_params", "apply_recenter", "photo_camera"]


@dataclass(frozen=True)
class Recenter:
    """shift (tx, ty) in pixels, scale s, and the image size (width, height) it was computed for."""

    shift: tuple
    scale: float
    size: tuple

    def to_dict(self) -> dict:
        return {"shift": list(self.shift), "scale": self.scale, "size": list(self.size)}


def recenter_params(mask: np.ndarray, min_area: float = 0.2) -> Recenter:
    """Shift and scale that centre the mask's bounding box and grow it to ``min_area`` of the image."""
    m = np.asarray(mask) > 0.5
    if m.ndim != 2:
        raise InputError(f"mask must be (H, W), got {m.shape}")
    if not m.any():
        raise InputError("the object mask is empty: nothing to recentre (check the mask or its threshold)")
    H, W = m.shape
    rows, cols = np.nonzero(m.any(1))[0], np.nonzero(m.any(0))[0]
    rmin, rmax, cmin, cmax = rows[0], rows[-1], cols[0], cols[-1]
    # Pixel centres: the bbox spans [cmin, cmax + 1) in continuous coordinates.
    centre = np.array([(cmin + cmax + 1) / 2.0, (rmin + rmax + 1) / 2.0])
    shift = np.array([W / 2.0, H / 2.0]) - centre
    area = m.sum() / (H * W)
    s = 1.0
    if area < min_area:
        s = min(np.sqrt(min_area / area), H / (rmax - rmin + 1), W / (cmax - cmin + 1))
    return Recenter((float(shift[0]), float(shift[1])), float(s), (W, H))


def _forward_matrix(rec: Recenter) -> np.ndarray:
    W, H = rec.size
    c = np.array([W / 2.0, H / 2.0])
    t = np.array(rec.shift)
    A = np.eye(3)
    A[:2, :2] *= rec.scale
    A[:2, 2] = c + rec.scale * (t - c)
    return A  # x2 = A x0 (homogeneous pixel coordinates)


def apply_recenter(image: np.ndarray, mask: np.ndarray, rec: Recenter):
    """Warp (H, W, C) image and (H, W) mask into the recentred frame (bilinear; outside is 0)."""
    A_inv = np.linalg.inv(_forward_matrix(rec))  # PIL maps output pixels to input pixels
    coeffs = tuple(A_inv[:2].reshape(-1))
    W, H = rec.size

    def warp(a):
        chans = a[..., None] if a.ndim == 2 else a
        out = [np.asarray(Image.fromarray(chans[..., k].astype(np.float32), "F").transform(
            (W, H), Image.AFFINE, coeffs, resample=Image.BILINEAR)) for k in range(chans.shape[-1])]
        o = np.stack(out, -1)
        return o[..., 0] if a.ndim == 2 else o

    return warp(np.asarray(image, np.float32)), warp(np.asarray(mask, np.float32))


def photo_camera(reference: Camera, rec: Recenter) -> Camera:
    """The camera that renders what ``reference`` sees in the recentred frame at its original place."""
    W, H = rec.size
    if (reference.width, reference.height) != (W, H):
        reference = reference.resized(W, H)
    cx = W / 2.0 - rec.shift[0] + (reference.cx - W / 2.0) / rec.scale
    cy = H / 2.0 - rec.shift[1] + (reference.cy - H / 2.0) / rec.scale
    return reference.replace(fx=reference.fx / rec.scale, fy=reference.fy / rec.scale,
                             cx=np.float32(cx), cy=np.float32(cy))
