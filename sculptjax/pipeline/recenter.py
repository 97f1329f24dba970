"""Recentring as the official code does it, recorded as a camera transform.

The official ``move_to_center.py`` shifts the object's bounding-box centre to the image centre,
then, if the object covers less than ``min_area`` of the image, scales it about the centre by
``s = min(sqrt(min_area / area), H / bbox_h, W / bbox_w)``. With ``t`` the shift and ``c`` the image
centre, a recentred pixel x2 and an original pixel x0 relate by ``x2 = c + s (x0 + t - c)``.

A reference camera with focal f and principal point c that sees the object in the recentred frame
therefore sees it in the original photo with focal ``f / s`` and principal point ``c - t``:
``photo_camera`` returns that camera, so the edited object is composited back by camera geometry
rather than by warping images.

``recenter.method: fit`` goes one step further: ``fit_photo_camera`` starts from that camera and
refines elevation, azimuth, distance and the principal point (and the field of view with
``fit_fovy``) so that the reconstructed mesh's silhouette matches the photo's mask
(``raster.fit_camera``); the coarse render then sits in the photo by geometry, not by the crop's
bounding box alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Tuple

import numpy as np
from PIL import Image

from sculptjax.core import Camera
from sculptjax.errors import InputError

__all__ = ["Recenter", "recenter_params", "apply_recenter", "photo_camera", "RECENTER_METHODS", "fit_photo_camera",
           "camera_to_dict", "camera_from_dict"]

RECENTER_METHODS = ("bbox", "fit")
"""How the render is placed in the photo: the official crop's camera, or that camera fitted."""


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


def fit_photo_camera(mesh, mask: np.ndarray, init: Camera, *, fit_fovy: bool = False, size: int = 128,
                     steps: int = 150, starts: int = 5) -> Tuple[Camera, dict]:
    """``init`` refined to the photo's (H, W) mask by the mesh's silhouette (``raster.fit_camera``
    from the first ``starts`` of its ``DEFAULT_OFFSETS``).

    Returns the fitted camera (the photo's size) and a summary: the fitted numbers, the loss, and
    the silhouette IoU of the initial and the fitted camera at the fitting resolution.
    """
    from sculptjax.raster import DEFAULT_OFFSETS, fit_camera

    fields = ("elevation", "azimuth", "distance", "principal") + (("fovy",) if fit_fovy else ())
    res = fit_camera(mesh, mask, init, fit=fields, size=size, steps=steps, offsets=DEFAULT_OFFSETS[:starts])
    iou_init, iou_fit = _silhouette_ious(mesh, np.asarray(mask) > 0.5, (init, res.camera))
    summary = {"params": {k: float(v) for k, v in res.params._asdict().items()}, "loss": float(res.loss),
               "iou_init": iou_init, "iou_fit": iou_fit, "start": res.best}
    return res.camera, summary


def _silhouette_ious(mesh, mask: np.ndarray, cameras) -> Tuple[float, ...]:
    """The IoU of the mesh's silhouette and ``mask`` for each camera (of the mask's size), with one
    raster plan measured over all of them: one compiled render, where a plan per camera may be two."""
    import jax
    import jax.numpy as jnp

    from sculptjax.core import Scene
    from sculptjax.raster import render, render_precompute

    scene = Scene.create([mesh], cameras[0])
    pre = render_precompute(scene, jax.tree.map(lambda *v: jnp.stack([jnp.asarray(x) for x in v]), *cameras))
    ious = []
    for cam in cameras:
        m = np.asarray(render(scene, cam, precomputed=pre, outputs=("mask",)).mask) > 0.5
        ious.append(float((m & mask).sum() / max(1, (m | mask).sum())))
    return tuple(ious)


def camera_to_dict(camera: Camera) -> dict:
    """A camera as JSON-ready numbers (view matrix, intrinsics, clip planes, size)."""
    return {"world_to_camera": np.asarray(camera.world_to_camera).tolist(),
            **{k: float(getattr(camera, k)) for k in ("fx", "fy", "cx", "cy", "near", "far")},
            "width": camera.width, "height": camera.height}


def camera_from_dict(d: dict) -> Camera:
    """The inverse of ``camera_to_dict``."""
    try:
        return Camera.create(np.asarray(d["world_to_camera"], np.float32), width=int(d["width"]),
                             height=int(d["height"]), fx=d["fx"], fy=d["fy"], cx=d["cx"], cy=d["cy"],
                             near=d["near"], far=d["far"])
    except (KeyError, TypeError, ValueError) as e:
        raise InputError("a camera record needs world_to_camera, fx, fy, cx, cy, near, far, width and height: "
                         f"{e}") from None
