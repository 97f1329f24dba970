"""Host-side validation of the rasterizer's inputs (clip positions, faces, resolution).

Shared by ``rasterize`` and ``raster_plan``: each check runs where the values are concrete and
raises an ``InputError`` naming the bad input; traced values are checked for shape and dtype only.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sculptjax.errors import InputError

__all__ = ["MAX_RESOLUTION", "is_concrete", "check_resolution", "check_raster_inputs"]

MAX_RESOLUTION = 8192  # largest image side accepted by rasterize


def is_concrete(x) -> bool:
    """Whether ``x`` is a value (not a tracer), so that its entries can be checked on the host."""
    return not isinstance(x, jax.core.Tracer)


def check_resolution(resolution):
    """``resolution`` (int or (H, W)) as a (H, W) tuple of ints in 1..MAX_RESOLUTION."""
    if isinstance(resolution, (int, np.integer)):
        hw = (int(resolution), int(resolution))
    else:
        try:
            hw = tuple(int(r) for r in resolution)
        except TypeError:
            raise InputError(f"resolution must be an int or (height, width), got {resolution!r}") from None
        if len(hw) != 2:
            raise InputError(f"resolution must be an int or (height, width), got {resolution!r}")
    if min(hw) < 1 or max(hw) > MAX_RESOLUTION:
        raise InputError(f"resolution {hw} must have sides in 1..{MAX_RESOLUTION}")
    return hw


def check_raster_inputs(pos_clip, faces, resolution):
    """Validate on the host where the values are concrete; returns (float32 pos, int32 faces, (H, W))."""
    hw = check_resolution(resolution)
    pos = jnp.asarray(pos_clip)
    if pos.ndim not in (2, 3) or pos.shape[-1] != 4:
        raise InputError(f"pos_clip must have shape (V, 4) or (B, V, 4), got {pos.shape}")
    if not jnp.issubdtype(pos.dtype, jnp.floating):
        raise InputError(f"pos_clip must be floating point, got {pos.dtype}")
    if is_concrete(pos_clip) and not np.isfinite(np.asarray(pos_clip)).all():
        bad = np.argwhere(~np.isfinite(np.asarray(pos)))[0]
        raise InputError(f"pos_clip contains NaN or inf (first at index {tuple(int(b) for b in bad)})")
    if is_concrete(faces):
        f = np.asarray(faces)
        if f.ndim != 2 or f.shape[1] != 3:
            raise InputError(f"faces must have shape (F, 3), got {f.shape}")
        if f.size and not np.issubdtype(f.dtype, np.integer):
            raise InputError(f"faces must be integer indices, got dtype {f.dtype}")
        if f.size and (f.min() < 0 or f.max() >= pos.shape[-2]):
            k = int(np.argwhere((f < 0) | (f >= pos.shape[-2]))[0][0])
            raise InputError(f"faces[{k}] = {f[k].tolist()} indexes outside the {pos.shape[-2]} "
                             "vertices of pos_clip")
        faces = f.astype(np.int32)
    else:
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise InputError(f"faces must have shape (F, 3), got {faces.shape}")
        faces = faces.astype(jnp.int32)
    return pos.astype(jnp.float32), faces, hw
