"""Attribute planes: per-pixel attributes straight from the visible triangle's setup.

Notation (one view): F triangles, C attribute channels, H x W pixels; ``TriangleSetup`` fields
as in ``clip``. With the edge functions l_k = ea_k u + eb_k v + ec_k (u = X - ox, v = Y - oy) and
the corner weights rw_k, perspective-correct interpolation of a per-corner attribute a_k is

    a(X, Y) = sum_k a_k rw_k l_k / sum_k rw_k l_k = a_0 + (P u + Q v + R) / (Pd u + Qd v + Rd),

a ratio of two planes whose coefficients (P = sum_k (a_k - a_0) rw_k ea_k, ...) depend on the
triangle only (rational linear interpolation, Olano & Greer 1997; what GPU rasterizers do).
The denominator is the interpolated 1 / w, so its inverse is the clip w at the pixel, the
camera-space depth of a perspective camera: no attribute planes are needed for depth. In the
screen-space form (sum_k l_k = 1) it is written as rw_0 + sum_k (rw_k - rw_0) l_k, for the same
reason as the attributes below; the homogeneous form (rw_k = 1, sum_k l_k = 1 / w) keeps the
sum itself.
Taking the attribute relative to its first corner keeps the rounding of thin (edge-on) triangles,
whose edge terms are large and cancel, proportional to the attribute's variation over the
triangle, not to its size. It is
the same value as ``interpolate(attr, rasterize(...), faces)`` up to float rounding, but per
pixel it reads 5 + 4 C numbers of the visible triangle instead of 11 for the barycentrics plus,
per attribute, its three corner indices and values. ``render`` uses it; ``rasterize`` and
``interpolate`` stay the public, nvdiffrast-shaped ops. Differentiable in the setup (hence the
clip positions) and in the attributes.
"""

from __future__ import annotations

from typing import Optional, Tuple

import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from sculptjax.raster.clip import TriangleSetup, pixel_grid_ndc

__all__ = ["attribute_planes", "eval_planes"]


def attribute_planes(s: TriangleSetup, corners: Optional[Float[Array, "C 3 F"]]) -> Float[Array, "R F1"]:
    """Per-triangle plane coefficients of C attributes: (5 + 4 C, F + 1) rows
    ox, oy, Pd, Qd, Rd (the 1 / w plane), then a_0, P, Q, R of each channel (the dummy last
    triangle gets zeros); corners None gives the first five rows only (depth alone).
    One stacked array: returned as separate rows, XLA:CPU fused their arithmetic into the
    per-pixel gathers (the sums over corners then ran once per pixel, not once per triangle).

    corners: (C, 3, F) channel c of the attribute at corner k of every triangle (e.g.
    ``attr.T[:, faces.T]``). Channel- and corner-major, like the setup's fields, so that every
    quantity is a contiguous (F,) row (faster to read than (F, 3) columns).
    """
    # rw_k times each edge term, (3, F+1); sums over the three corners are written out: a
    # reduction over an axis of 3 is a slow kernel on XLA:CPU
    wa, wb, wc = (s.rw * e for e in (s.ea, s.eb, s.ec))
    corner_sum = lambda q: q[0] + q[1] + q[2]
    drw = s.rw - s.rw[0:1]
    den = [jnp.where(s.homogeneous, corner_sum(wk), corner_sum(drw * e))
           for wk, e in ((wa, s.ea), (wb, s.eb), (wc, s.ec))]
    den[2] = den[2] + jnp.where(s.homogeneous, 0.0, s.rw[0])
    rows = [s.ox, s.oy] + den
    if corners is None:
        return jnp.stack(rows, 0)
    a = jnp.pad(corners.astype(jnp.float32), ((0, 0), (0, 0), (0, 1)))  # (C, 3, F+1)
    # all channels at once, (C, F+1) arrays: a loop over the channels traced (and so compiled,
    # forward and backward) the same arithmetic once per channel
    rel = a - a[:, 0:1]
    per_channel = [a[:, 0]] + [rel[:, 0] * wk[0] + rel[:, 1] * wk[1] + rel[:, 2] * wk[2] for wk in (wa, wb, wc)]
    n_ch = a.shape[0]
    channel_rows = jnp.stack(per_channel, 1).reshape(4 * n_ch, -1)  # a_0, P, Q, R of each channel
    return jnp.concatenate([jnp.stack(rows, 0), channel_rows], 0)


def eval_planes(planes: Float[Array, "R F1"], tri_id: Int[Array, "H W"]
                ) -> Tuple[Float[Array, "H W C"], Float[Array, "H W"]]:
    """Attributes and clip w (camera depth) of the visible triangle at every pixel centre, both
    0 where ``tri_id`` is -1.

    planes: ``attribute_planes`` rows; tri_id: (H, W) from the rasterizer's visibility pass.
    One gather of all rows per pixel (XLA:CPU fuses it into the arithmetic; its transpose is
    one scatter-add, not one per row).
    """
    height, width = tri_id.shape
    n_ch = (planes.shape[0] - 5) // 4
    X, Y = pixel_grid_ndc(height, width)
    tid = tri_id.reshape(-1)
    t = jnp.maximum(tid, 0)
    c = planes.at[:, t].get(mode="promise_in_bounds")  # (R, H*W)
    u, v = X - c[0], Y - c[1]
    den = c[2] * u + c[3] * v + c[4]
    inv = 1.0 / jnp.where(den == 0, 1.0, den)
    hit = tid >= 0
    depth = jnp.where(hit, inv, 0.0).reshape(height, width)
    if not n_ch:
        return jnp.zeros((height, width, 0), jnp.float32), depth
    g = c[5:].reshape(n_ch, 4, -1)  # all channels at once (see attribute_planes)
    out = (g[:, 0] + (g[:, 1] * u + g[:, 2] * v + g[:, 3]) * inv).T
    return jnp.where(hit[:, None], out, 0.0).reshape(height, width, n_ch), depth
