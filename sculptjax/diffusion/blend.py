"""Background blend-in for the enhancement sampler (Image Sculpting, Sec. 3.3 / Algorithm 1).

Notation:
    z      (h, w, C)  the target latent after a denoising step, at noise level t_prev
    b      (h, w, C)  the latent of the inpainted background (VAE posterior mean)
    m      (h, w)     the object mask, dilated in pixel space, resized (nearest) to latent size
    abar_t            alphas_cumprod[t] of the DDPM schedule

After every denoising step the sampler keeps the object region of ``z`` and overwrites the rest
with the background pushed to the same noise level (the official code's ``use_masks`` branch):

    z <- m * z + (1 - m) * (sqrt(abar_t) * b + sqrt(1 - abar_t) * n),   n ~ N(0, I) fresh each step

At the last step the target level is the clean image, so the blend is ``m*z + (1-m)*b`` and the
final latent equals the background's latent exactly outside the mask.

The dilation uses a square (k x k) window of ones, as ``cv2.dilate(mask, np.ones((41, 41)))`` in
the official code; the resize to latent size is torch's ``F.interpolate(mode="nearest")``
(source index = floor(i * in / out)).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Float

from sculptjax.errors import InputError

__all__ = [
    "dilate_mask",
    "resize_mask_nearest",
    "latent_mask",
    "noise_to_level",
    "blend_in",
    "OFFICIAL_DILATION",
]

OFFICIAL_DILATION = 41
"""Side of the square dilation kernel of the official code (pixels)."""


def dilate_mask(mask: Float[Array, "H W"], kernel_size: int = OFFICIAL_DILATION) -> Float[Array, "H W"]:
    """Grey dilation of ``mask`` by a ``kernel_size`` x ``kernel_size`` square of ones.

    Equals ``cv2.dilate(mask, np.ones((k, k)))`` for odd k (anchor at the centre; pixels outside
    the image do not contribute). ``kernel_size`` 1 (or 0) returns the mask unchanged.
    """
    mask = jnp.asarray(mask, jnp.float32)
    if mask.ndim != 2:
        raise InputError(f"dilate_mask expects an (H, W) mask, got shape {mask.shape}")
    k = int(kernel_size)
    if k < 0:
        raise InputError(f"dilation kernel size must be >= 0, got {kernel_size}")
    if k <= 1:
        return mask
    lo = (k - 1) // 2  # cv2's anchor for even sizes is k // 2 from the left: pad k-1-lo on the right
    hi = k - 1 - lo
    return lax.reduce_window(mask, -jnp.inf, lax.max, (k, k), (1, 1), ((lo, hi), (lo, hi)))


def resize_mask_nearest(mask: Float[Array, "H W"], size: tuple[int, int]) -> Float[Array, "h w"]:
    """Nearest-neighbour resize with torch's ``F.interpolate(mode='nearest')`` indexing."""
    mask = jnp.asarray(mask, jnp.float32)
    if mask.ndim != 2:
        raise InputError(f"resize_mask_nearest expects an (H, W) mask, got shape {mask.shape}")
    H, W = mask.shape
    h, w = int(size[0]), int(size[1])
    if h <= 0 or w <= 0:
        raise InputError(f"target mask size must be positive, got {size}")
    # torch computes floor(dst_index * (in / out)) in float32.
    rows = jnp.minimum(jnp.floor(jnp.arange(h, dtype=jnp.float32) * jnp.float32(H / h)).astype(jnp.int32), H - 1)
    cols = jnp.minimum(jnp.floor(jnp.arange(w, dtype=jnp.float32) * jnp.float32(W / w)).astype(jnp.int32), W - 1)
    return mask[rows][:, cols]


def latent_mask(mask: Float[Array, "H W"], latent_size: tuple[int, int],
                kernel_size: int = OFFICIAL_DILATION) -> Float[Array, "h w"]:
    """The blend-in mask m: binarised object mask, dilated in pixels, resized to latent size."""
    m = (jnp.asarray(mask, jnp.float32) > 0.5).astype(jnp.float32)
    return resize_mask_nearest(dilate_mask(m, kernel_size), latent_size)


def noise_to_level(latent: Float[Array, "*B h w C"], noise: Float[Array, "*B h w C"],
                   alpha_bar: Float[Array, ""]) -> Float[Array, "*B h w C"]:
    """DDPM forward process q(z_t | z_0): sqrt(abar) z0 + sqrt(1 - abar) n (diffusers ``add_noise``)."""
    a = jnp.asarray(alpha_bar, jnp.float32)
    return jnp.sqrt(a) * latent + jnp.sqrt(1.0 - a) * noise


def blend_in(z: Float[Array, "*B h w C"], bg_latent: Float[Array, "*B h w C"], mask: Float[Array, "h w"],
             alpha_bar_prev: Float[Array, ""], key: jax.Array) -> Float[Array, "*B h w C"]:
    """One blend-in: ``m*z + (1-m)*noise(bg, t_prev)`` with fresh Gaussian noise drawn from ``key``.

    ``alpha_bar_prev`` is abar at the level ``z`` is at (1.0 for the clean, final latent: then the
    background is copied exactly).
    """
    n = jax.random.normal(key, bg_latent.shape, jnp.float32)
    m = jnp.asarray(mask, jnp.float32)[..., None]
    noisy_bg = noise_to_level(bg_latent, n, alpha_bar_prev)
    return m * z + (1.0 - m) * noisy_bg
