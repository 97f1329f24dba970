"""``texture``: texture lookups with nearest, bilinear and trilinear (mip-mapped) filtering.

Notation: a texture image is (Ht, Wt, C), row 0 at the top. UVs follow the Mesh convention (u to
the right, v up): texel-space position of (u, v) is px = u * Wt - 0.5, py = (1 - v) * Ht - 0.5, so
texel (row r, col c) has its centre at u = (c + 0.5) / Wt, v = 1 - (r + 0.5) / Ht.
Mip level k has size (max(1, Ht >> k), max(1, Wt >> k)) and is the 2x2 box average of level k-1
(an odd side is edge-padded first). The level of detail is the OpenGL one,
    lod = log2(max(|d(u Wt, v Ht)/dx|, |d(u Wt, v Ht)/dy|)),
with the UV derivatives per pixel that ``interpolate(..., derivatives=True)`` gives.
Gradients flow to the texture (all filters) and to uv (linear filters; nearest is piecewise
constant in uv, its uv gradient is 0, as in nvdiffrast).
"""

from __future__ import annotations

from typing import NamedTuple, Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from sculptjax.errors import InputError

__all__ = ["texture", "texture_mipmaps", "MipStack", "FILTERS", "WRAPS"]

FILTERS = ("nearest", "linear", "linear-mipmap-linear")
WRAPS = ("clamp", "repeat")


class MipStack(NamedTuple):
    """All mip levels of a texture packed in one array (precompute once, sample many times).

    Fields:
        data: (sum_k Hk*Wk, C) texels of all levels, level after level, row-major.
        sizes: static tuple of (Hk, Wk) per level.
    """

    data: Float[Array, "N C"]
    sizes: Tuple[Tuple[int, int], ...]


def _check_image(image, name="image"):
    if not hasattr(image, "ndim"):
        image = jnp.asarray(image)
    if image.ndim != 3 or min(image.shape) < 1:
        raise InputError(f"{name} must be an (H, W, C) texture, got shape {tuple(image.shape)}")
    if not jnp.issubdtype(image.dtype, jnp.floating):
        raise InputError(f"{name} must be floating point, got {image.dtype}")
    return image


def _downsample(img):
    h, w = img.shape[:2]
    if h > 1 and h % 2:
        img = jnp.concatenate([img, img[-1:]], 0)
    if w > 1 and w % 2:
        img = jnp.concatenate([img, img[:, -1:]], 1)
    h2, w2 = max(1, img.shape[0] // 2), max(1, img.shape[1] // 2)
    fh, fw = img.shape[0] // h2, img.shape[1] // w2
    return img.reshape(h2, fh, w2, fw, -1).mean(axis=(1, 3))


def texture_mipmaps(image: Float[Array, "Ht Wt C"], max_levels: Optional[int] = None) -> MipStack:
    """Build the mip pyramid of ``image`` (differentiable; gradients flow back to level 0)."""
    image = _check_image(image)
    levels = [image]
    while max(levels[-1].shape[:2]) > 1 and (max_levels is None or len(levels) < max_levels):
        levels.append(_downsample(levels[-1]))
    sizes = tuple((int(l.shape[0]), int(l.shape[1])) for l in levels)
    data = jnp.concatenate([l.reshape(-1, image.shape[2]) for l in levels], 0)
    return MipStack(data, sizes)


def _wrap(idx, n, wrap):
    if wrap == "repeat":
        if isinstance(n, int) and n & (n - 1) == 0:
            return idx & (n - 1)  # the same as mod for a power of two, without its sign fix-ups
        return jnp.mod(idx, n)
    return jnp.clip(idx, 0, n - 1)


def _bilinear(data, offset, h, w, u, v, wrap):
    """Bilinear sample of a (h, w) level stored at ``offset`` in ``data`` (h, w may be arrays)."""
    px = u * jnp.asarray(w).astype(u.dtype) - 0.5
    py = (1.0 - v) * jnp.asarray(h).astype(v.dtype) - 0.5
    x0f, y0f = jnp.floor(px), jnp.floor(py)
    fx, fy = (px - x0f)[..., None], (py - y0f)[..., None]
    x0, y0 = x0f.astype(jnp.int32), y0f.astype(jnp.int32)
    xs = [_wrap(x0, w, wrap), _wrap(x0 + 1, w, wrap)]
    ys = [_wrap(y0, h, wrap), _wrap(y0 + 1, h, wrap)]
    t = lambda yy, xx: data[offset + yy * w + xx]
    top = t(ys[0], xs[0]) * (1 - fx) + t(ys[0], xs[1]) * fx
    bot = t(ys[1], xs[0]) * (1 - fx) + t(ys[1], xs[1]) * fx
    return top * (1 - fy) + bot * fy


def texture(image, uv: Float[Array, "... 2"], *, filter: str = "linear", wrap: str = "clamp",
            uv_da: Optional[Float[Array, "... 2 2"]] = None, mip: Optional[MipStack] = None,
            max_mip_level: Optional[int] = None, lod_bias=0.0) -> Float[Array, "... C"]:
    """Sample ``image`` at ``uv`` (nvdiffrast's ``texture``).

    Args:
        image: (Ht, Wt, C) float texture (ignored when ``mip`` is given, may then be None).
        uv: (..., 2) texture coordinates, any leading shape (e.g. (B, H, W, 2)).
        filter: 'nearest', 'linear' (bilinear) or 'linear-mipmap-linear' (trilinear).
        wrap: 'clamp' (edge texels repeat outside [0, 1]) or 'repeat' (tiling).
        uv_da: (..., 2, 2) derivatives d(u, v)/d(x, y) in pixels, required by the mipmap filter
            (``interpolate(uv, frags, uv_faces, derivatives=True)`` returns them).
        mip: a precomputed ``texture_mipmaps(image)``; built on the fly when None.
        max_mip_level: highest level used (None: all).
        lod_bias: added to the level of detail (traced; 0 is OpenGL's choice).

    Returns:
        (..., C) filtered texels.
    """
    if filter not in FILTERS:
        raise InputError(f"filter must be one of {FILTERS}, got {filter!r}")
    if wrap not in WRAPS:
        raise InputError(f"wrap must be one of {WRAPS}, got {wrap!r}")
    uv = jnp.asarray(uv)
    if uv.shape[-1:] != (2,):
        raise InputError(f"uv must have shape (..., 2), got {uv.shape}")
    if mip is None:
        image = _check_image(image)
    u, v = uv[..., 0], uv[..., 1]
    if filter == "nearest":
        h, w = image.shape[:2]
        x = _wrap(jnp.floor(jax.lax.stop_gradient(u) * w).astype(jnp.int32), w, wrap)
        y = _wrap(jnp.floor((1.0 - jax.lax.stop_gradient(v)) * h).astype(jnp.int32), h, wrap)
        return image[y, x]
    if filter == "linear":
        h, w = image.shape[:2]
        return _bilinear(image.reshape(-1, image.shape[2]), 0, h, w, u, v, wrap)

    if uv_da is None:
        raise InputError("filter='linear-mipmap-linear' needs uv_da (..., 2, 2): use "
                         "interpolate(..., derivatives=True) on fragments rasterized with derivatives=True")
    uv_da = jnp.asarray(uv_da)
    if uv_da.shape != uv.shape + (2,):
        raise InputError(f"uv_da must have shape {uv.shape + (2,)}, got {uv_da.shape}")
    if mip is None:
        mip = texture_mipmaps(image)
    sizes = mip.sizes if max_mip_level is None else mip.sizes[:max(1, int(max_mip_level) + 1)]
    n_lv = len(sizes)
    h0, w0 = sizes[0]
    scale = jnp.array([w0, h0], jnp.float32)
    gx = uv_da[..., :, 0] * scale  # footprint of one pixel step along x, in texels
    gy = uv_da[..., :, 1] * scale
    rho2 = jnp.maximum(jnp.sum(gx * gx, -1), jnp.sum(gy * gy, -1))
    lod = 0.5 * jnp.log2(jnp.maximum(rho2, 1e-20)) + lod_bias
    lod = jnp.clip(lod, 0.0, float(n_lv - 1))
    k0f = jnp.floor(jax.lax.stop_gradient(lod))
    frac = (lod - k0f)[..., None]
    k0 = k0f.astype(jnp.int32)
    k1 = jnp.minimum(k0 + 1, n_lv - 1)
    hs = jnp.array([s[0] for s in sizes], jnp.int32)
    ws = jnp.array([s[1] for s in sizes], jnp.int32)
    offs = jnp.array(np.concatenate([[0], np.cumsum([s[0] * s[1] for s in sizes])[:-1]]), jnp.int32)

    def at(k):
        return _bilinear(mip.data, offs[k], hs[k], ws[k], u, v, wrap)

    return at(k0) * (1 - frac) + at(k1) * frac
