"""Images: PNG/JPEG (8- and 16-bit, grayscale, palette, RGBA) and EXR, as float32 arrays.

``load_image`` returns (rgb (H, W, 3) float32 in [0, 1], mask (H, W) float32 or None); an alpha
channel becomes the mask. ``save_image`` writes PNG/JPEG/EXR atomically.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Tuple

import numpy as np
from PIL import Image, UnidentifiedImageError

from sculptjax.errors import InputError
from sculptjax.io.atomic import atomic_path

__all__ = ["load_image", "save_image", "load_mask", "load_masked_image", "to_uint8"]

_EXR = (".exr",)


def _check_file(path) -> Path:
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p} is a folder; give the image file")
    if not p.is_file():
        raise InputError(f"image file {p} does not exist")
    return p


def load_image(path) -> Tuple[np.ndarray, Optional[np.ndarray]]:
    """Read an image file into (rgb (H, W, 3) float32 in [0, 1], alpha mask (H, W) or None)."""
    p = _check_file(path)
    if p.suffix.lower() in _EXR:
        from sculptjax.io.depth import read_exr_channels

        ch = read_exr_channels(p)
        if all(c in ch for c in "RGB"):
            rgb = np.stack([ch["R"], ch["G"], ch["B"]], -1).astype(np.float32)
        elif len(ch) == 1:
            rgb = np.repeat(next(iter(ch.values()))[..., None], 3, -1).astype(np.float32)
        else:
            raise InputError(f"EXR image {p} has channels {sorted(ch)}; expected R, G, B (and A)")
        return rgb, (ch["A"].astype(np.float32) if "A" in ch else None)
    try:
        with Image.open(p) as im:
            im.load()
            return _pil_to_float(im, p)
    except InputError:
        raise
    except UnidentifiedImageError:
        raise InputError(f"{p} is not a readable image (PNG, JPEG or EXR expected)") from None
    except Image.DecompressionBombError as e:
        raise InputError(f"image {p} is too large to read safely: {e}") from None
    except (OSError, SyntaxError, ValueError, EOFError) as e:  # PIL's errors for corrupt files
        raise InputError(f"cannot read image {p}: {e}") from None


def _pil_to_float(im: Image.Image, p: Path):
    if im.width == 0 or im.height == 0:
        raise InputError(f"image {p} has zero size")
    mode = im.mode
    if mode == "P":
        im = im.convert("RGBA" if "transparency" in im.info else "RGB")
        mode = im.mode
    if mode in ("I;16", "I;16B", "I;16L", "I"):
        a = np.asarray(im, dtype=np.float64)
        scale = 65535.0 if mode.startswith("I;16") or a.max() > 255 else 255.0
        g = (a / scale).astype(np.float32)
        return np.repeat(g[..., None], 3, -1), None
    if mode == "F":
        g = np.asarray(im, dtype=np.float32)
        return np.repeat(g[..., None], 3, -1), None
    if mode in ("1", "L"):
        g = np.asarray(im.convert("L"), dtype=np.float32) / 255.0
        return np.repeat(g[..., None], 3, -1), None
    if mode == "LA":
        a = np.asarray(im, dtype=np.float32) / 255.0
        return np.repeat(a[..., :1], 3, -1), a[..., 1]
    if mode == "RGBA":
        a = np.asarray(im, dtype=np.float32) / 255.0
        return a[..., :3], a[..., 3]
    if mode == "RGB":
        return np.asarray(im, dtype=np.float32) / 255.0, None
    if mode in ("RGBa", "La"):
        return _pil_to_float(im.convert("RGBA"), p)
    return np.asarray(im.convert("RGB"), dtype=np.float32) / 255.0, None


def load_mask(path, threshold: float | None = None) -> np.ndarray:
    """A mask file as (H, W) float32 in [0, 1]: its alpha channel if it has one, else its luminance."""
    rgb, alpha = load_image(path)
    m = alpha if alpha is not None else rgb.mean(-1)
    if threshold is not None:
        m = (m > threshold).astype(np.float32)
    return m


def to_uint8(img: np.ndarray) -> np.ndarray:
    """Float image in [0, 1] to uint8 with rounding (values outside are clipped)."""
    return np.clip(np.round(np.asarray(img, np.float64) * 255.0), 0, 255).astype(np.uint8)


def save_image(path, image, mask=None) -> Path:
    """Write an (H, W), (H, W, 1|3|4) float image in [0, 1] (or uint8) to PNG/JPEG/EXR, atomically.

    ``mask`` (H, W) adds an alpha channel. 16-bit PNG is written for uint16 input.
    """
    p = Path(path)
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (3, 4)) or min(a.shape[:2]) < 1:
        raise InputError(f"cannot save an image of shape {a.shape} to {p}; expected (H, W[, 1|3|4])")
    if mask is not None:
        m = np.asarray(mask, np.float32)
        if m.shape != a.shape[:2]:
            raise InputError(f"mask shape {m.shape} does not match image {a.shape[:2]}")
        base = a if a.ndim == 3 else np.repeat(a[..., None], 3, -1)
        base = base.astype(np.float32) / 255.0 if base.dtype == np.uint8 else base[..., :3]
        a = np.concatenate([base, m[..., None]], -1)
    suffix = p.suffix.lower()
    if suffix in _EXR:
        from sculptjax.io.depth import write_exr_channels

        f = a.astype(np.float32)
        names = "Y" if f.ndim == 2 else "RGBA"[: f.shape[2]]
        chans = {"Y": f} if f.ndim == 2 else {n: f[..., i] for i, n in enumerate(names)}
        return write_exr_channels(p, chans)
    if suffix not in (".png", ".jpg", ".jpeg"):
        raise InputError(f"unsupported image extension {p.suffix!r} for {p}; use .png, .jpg or .exr")
    if a.dtype == np.uint16:
        if a.ndim != 2:
            raise InputError("16-bit images must be single-channel")
        im = Image.fromarray(a)
    else:
        u8 = a if a.dtype == np.uint8 else to_uint8(a)
        im = Image.fromarray(u8)
    if suffix in (".jpg", ".jpeg") and im.mode == "RGBA":
        im = im.convert("RGB")
    with atomic_path(p) as tmp:
        im.save(tmp, format="PNG" if suffix == ".png" else "JPEG", **({"quality": 95} if suffix != ".png" else {}))
    return p


def load_masked_image(image_path, mask_path=None) -> Tuple[np.ndarray, np.ndarray]:
    """(rgb (H, W, 3), mask (H, W)) of a square photo of one object: the mask from ``mask_path``
    or else the image's alpha. Raises InputError for a missing, mis-sized or empty mask, or a
    non-square image (the reference view is square)."""
    rgb, mask = load_image(image_path)
    if mask_path is not None:
        mask = load_mask(mask_path)
    if mask is None:
        raise InputError(f"{image_path} has no alpha channel, so the object is not segmented: save it as an "
                         "RGBA PNG whose alpha is the object mask, or pass --mask MASK.png (white = object, "
                         "same size as the image)")
    if mask.shape != rgb.shape[:2]:
        raise InputError(f"mask is {mask.shape[1]}x{mask.shape[0]} but the image is {rgb.shape[1]}x{rgb.shape[0]}")
    if float(np.max(mask)) <= 0.0:
        raise InputError(f"the object mask of {image_path} is empty (all zero): nothing to reconstruct; "
                         "check the alpha channel / --mask")
    if rgb.shape[0] != rgb.shape[1]:
        raise InputError(f"{image_path} is {rgb.shape[1]}x{rgb.shape[0]}; the reference view is square: crop or "
                         "pad it around the object first")
    return rgb, mask
