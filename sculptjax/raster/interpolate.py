"""``interpolate``: per-pixel attributes from rasterizer fragments (nvdiffrast's op).

Notation: B views, V attribute rows, F triangles, C channels, H x W pixels.
For a pixel covered by triangle t with perspective-correct barycentrics (b0, b1, b2)
    out = b0 * attr[faces[t, 0]] + b1 * attr[faces[t, 1]] + b2 * attr[faces[t, 2]],
0 on background. ``faces`` need not be the geometry faces: any (F, 3) index array over attr rows
works (per-corner UVs use ``uv_faces``). Differentiable in ``attr`` and, through the barycentrics,
in the clip positions that ``rasterize`` was given.
"""

from __future__ import annotations

from typing import Tuple, Union

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from sculptjax.errors import InputError
from sculptjax.raster.rasterize import Fragments
from sculptjax.raster.validate import is_concrete

__all__ = ["interpolate"]


def _one(attr, tri_id, bary, bary_db, faces):
    hit = tri_id >= 0
    f = faces[jnp.maximum(tri_id, 0)]  # (H, W, 3)
    a = [attr[f[..., k]] for k in range(3)]  # 3 x (H, W, C)
    out = a[0] * bary[..., 0:1] + a[1] * bary[..., 1:2] + a[2] * bary[..., 2:3]
    out = jnp.where(hit[..., None], out, 0.0)
    if bary_db is None:
        return out, None
    da = (a[0][..., None] * bary_db[..., 0:1, :] + a[1][..., None] * bary_db[..., 1:2, :]
          + a[2][..., None] * bary_db[..., 2:3, :])
    return out, jnp.where(hit[..., None, None], da, 0.0)


def interpolate(attr: Float[Array, "*B V C"], frags: Fragments, faces: Int[Array, "F 3"], *,
                derivatives: bool = False
                ) -> Union[Float[Array, "*B H W C"], Tuple[Float[Array, "*B H W C"], Float[Array, "*B H W C 2"]]]:
    """Interpolate vertex attributes over the visible triangles.

    Args:
        attr: (V, C) attributes shared by all views, or (B, V, C) per view.
        frags: output of ``rasterize`` (single view or B views).
        faces: (F, 3) int indices into the rows of ``attr`` (same F as rasterized).
        derivatives: also return screen-space derivatives (needs ``rasterize(...,
            derivatives=True)``): (..., H, W, C, 2) with d/dx (columns) and d/dy (rows, down).

    Returns:
        (..., H, W, C) interpolated attributes, 0 where ``tri_id == -1``; plus derivatives.
    """
    attr = jnp.asarray(attr)
    batched = frags.tri_id.ndim == 3
    if attr.ndim not in (2, 3) or (attr.ndim == 3 and not batched):
        raise InputError(f"attr must be (V, C) or (B, V, C) for batched fragments, got {attr.shape}")
    if not isinstance(faces, (jax.Array, np.ndarray)):
        faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise InputError(f"faces must have shape (F, 3), got {faces.shape}")
    if is_concrete(faces) and faces.size:
        # on the host: a concrete array closed over by a jitted function is checked there too
        # (its jnp min/max would be staged into the trace), and eager calls compile nothing
        f = np.asarray(faces)
        if f.min() < 0 or f.max() >= attr.shape[-2]:
            raise InputError(f"faces index outside the {attr.shape[-2]} rows of attr")
    faces = jnp.asarray(faces)
    if derivatives and frags.bary_db is None:
        raise InputError("derivatives=True needs fragments from rasterize(..., derivatives=True)")
    db = frags.bary_db if derivatives else None
    if batched:
        in_attr = 0 if attr.ndim == 3 else None
        out, da = jax.vmap(_one, in_axes=(in_attr, 0, 0, None if db is None else 0, None))(
            attr, frags.tri_id, frags.bary, db, faces)
    else:
        out, da = _one(attr, frags.tri_id, frags.bary, db, faces)
    return (out, da) if derivatives else out
