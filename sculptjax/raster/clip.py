"""Triangle setup in clip space: culling, near-plane handling, edge and depth planes, bounding boxes.

Notation (one view):
    F        number of triangles; H, W image size in pixels.
    v_k      clip-space vertex k = (x_k, y_k, z_k, w_k) of a triangle, k = 0, 1, 2.
    (X, Y)   normalised device coordinates (NDC) of a pixel centre: pixel (row i, col j) has
             X = (2 j + 1) / W - 1 and Y = 1 - (2 i + 1) / H (row 0 at the top, docs/architecture.md).
    l_i(X,Y) edge function of the edge opposite vertex k = i; affine in (X, Y) and >= 0 on the
             triangle for all three i (after normalisation by the triangle's signed area).
    zw(X,Y)  z/w of the triangle's plane at the pixel: affine in (X, Y) (Olano & Greer 1997).

Near-plane clipping is done *without* splitting triangles: every triangle is rasterized in 2D
homogeneous coordinates (Olano & Greer 1997, "Triangle scan conversion using 2D homogeneous
coordinates"). For triangles with all w > 0 (the usual case) the edge functions are the screen-space
ones, written relative to the triangle's first vertex for float32 accuracy on tiny triangles. For a
triangle with a vertex at or behind the eye (w <= 0) or projecting absurdly far off screen, the
edge functions are l = M^-1 (X, Y, 1) with M the 3x3 matrix of (x, y, w) columns; the pixels with
all l_i >= 0 and sum(l) > 0 are exactly the pixels whose ray meets the triangle in front of the eye
(no mirrored geometry), and zw = sum_i z_i l_i. The near and far planes then clip per pixel
(-1 <= zw <= 1), which is exactly what geometric clipping would give.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

__all__ = ["TriangleSetup", "triangle_setup", "needs_homogeneous", "per_view_tables", "map_views", "frustum_outside",
           "pixel_ndc", "pixel_grid", "pixel_grid_ndc", "HOMOGENEOUS_LIMIT"]

# A triangle whose projected vertices leave [-HOMOGENEOUS_LIMIT, HOMOGENEOUS_LIMIT] in NDC (or has
# a vertex with w <= 0) is set up in homogeneous form and rasterized on the full-screen path.
HOMOGENEOUS_LIMIT = 64.0


class TriangleSetup(NamedTuple):
    """Per-triangle rasterization data for one view, (F + 1,) arrays (the last row is a dummy).

    Fields:
        ox, oy: (F+1,) NDC origin of the affine functions below.
        ea, eb, ec: (3, F+1) edge functions l_i = ea_i (X-ox) + eb_i (Y-oy) + ec_i, normalised so
            that the triangle is where all three are >= 0 (corner-major: each l_i is a
            contiguous row, which the per-triangle arithmetic reads faster than columns).
        za, zb, zc: (F+1,) depth plane zw = za (X-ox) + zb (Y-oy) + zc.
        i0, j0: (F+1,) int32 first pixel row / column of the screen bounding box (clamped).
        size: (F+1,) int32 larger side of the bounding box in pixels (H*W+1 for the full screen).
        rw: (3, F+1) perspective weights of the corners: 1 / w_k in the screen-space form (where
            l_k are screen-space barycentrics), 1 in the homogeneous form (where l = M^-1 (X, Y, 1)
            already is proportional to the perspective-correct barycentrics). Perspective-correct
            barycentrics are b_k = l_k rw_k / sum_i l_i rw_i.
        valid: (F+1,) bool, False for culled, degenerate, off-screen or dummy triangles.
        homogeneous: (F+1,) bool, True where the homogeneous (full-screen) form is used.
    """

    ox: Float[Array, "F1"]
    oy: Float[Array, "F1"]
    ea: Float[Array, "3 F1"]
    eb: Float[Array, "3 F1"]
    ec: Float[Array, "3 F1"]
    za: Float[Array, "F1"]
    zb: Float[Array, "F1"]
    zc: Float[Array, "F1"]
    i0: Int[Array, "F1"]
    j0: Int[Array, "F1"]
    size: Int[Array, "F1"]
    rw: Float[Array, "3 F1"]
    valid: Bool[Array, "F1"]
    homogeneous: Bool[Array, "F1"]


def pixel_ndc(i, j, height: int, width: int):
    """NDC (X, Y) of the centre of pixel (row i, column j)."""
    x = (2.0 * j.astype(jnp.float32) + 1.0) / width - 1.0
    y = 1.0 - (2.0 * i.astype(jnp.float32) + 1.0) / height
    return x, y


def pixel_grid(height: int, width: int):
    """Row and column of every pixel, flattened row-major: two (H*W,) int32 arrays.

    From 2-D iotas, which XLA fuses into their consumers: ``divmod`` of a flat iota is two
    separate passes over the pixels, with the sign corrections of floor division."""
    i = jax.lax.broadcasted_iota(jnp.int32, (height, width), 0).reshape(-1)
    j = jax.lax.broadcasted_iota(jnp.int32, (height, width), 1).reshape(-1)
    return i, j


def pixel_grid_ndc(height: int, width: int):
    """NDC (X, Y) of every pixel centre, flattened row-major: two (H*W,) arrays."""
    return pixel_ndc(*pixel_grid(height, width), height, width)


def frustum_outside(x, y, z, w) -> Bool[Array, "F"]:
    """Frustum culling: all three corners outside the same clip plane. x, y, z, w: the three
    corners' clip coordinates, lists of three (F,) arrays."""
    beyond = lambda t: _all([t(k) for k in range(3)])
    return (beyond(lambda k: x[k] > w[k]) | beyond(lambda k: x[k] < -w[k])
            | beyond(lambda k: y[k] > w[k]) | beyond(lambda k: y[k] < -w[k])
            | beyond(lambda k: z[k] < -w[k]) | beyond(lambda k: z[k] > w[k]))


def needs_homogeneous(pos: Float[Array, "V 4"]) -> Bool[Array, ""]:
    """Whether some vertex is at or behind the eye or projects beyond HOMOGENEOUS_LIMIT / 2 (so
    that some triangle may need the homogeneous form; with a margin against rounding). Per vertex,
    not per triangle: a (V,) test instead of a pass over the corners."""
    x, y, w = pos[:, 0], pos[:, 1], pos[:, 3]
    lim = 0.5 * HOMOGENEOUS_LIMIT * w
    return jnp.any(~(w > 0) | ~(jnp.abs(x) <= lim) | ~(jnp.abs(y) <= lim))


def per_view_tables(tables, pos: Float[Array, "B V 4"], operands=()):
    """``tables(operands, p, hom=...)`` of every view (vmapped), without the homogeneous form
    unless some view needs it (``needs_homogeneous``; a ``lax.cond`` on all views at once, since
    under ``vmap`` a cond would run both branches).

    ``operands``: the arrays ``tables`` differentiates besides ``p`` (a pytree), passed
    explicitly because a ``custom_jvp`` function may not close over what is differentiated.
    Differentiated, it is the homogeneous setup alone (the custom JVP): its derivative equals the
    other branch's wherever that one is used, and one branch is linearized and transposed
    instead of two (a smaller gradient program, faster to trace and to compile).
    """
    both = lambda ops, ps, hom: jax.vmap(lambda p: tables(ops, p, hom=hom))(ps)

    @jax.custom_jvp
    def run(ops, ps):
        flat = ~jnp.any(jax.vmap(needs_homogeneous)(ps))
        return jax.lax.cond(flat, lambda: both(ops, ps, False), lambda: both(ops, ps, True))

    run.defjvp(lambda primals, tangents: jax.jvp(partial(both, hom=True), primals, tangents))
    return run(operands, pos)


def map_views(fn, xs):
    """``fn`` over the leading (views) axis of the pytree ``xs``, one view after another
    (``lax.map``); a single view is passed without the loop, whose trace, linearization and
    transpose cost more than the view's own (XLA removes a one-trip loop anyway)."""
    if jax.tree_util.tree_leaves(xs)[0].shape[0] != 1:
        return jax.lax.map(fn, xs)
    return jax.tree_util.tree_map(lambda a: a[None], fn(jax.tree_util.tree_map(lambda a: a[0], xs)))


def triangle_setup(pos: Float[Array, "V 4"], faces: Int[Array, "F 3"], height: int, width: int,
                   cull_backfaces: bool = False, live: Optional[Bool[Array, "F"]] = None,
                   homogeneous: bool = True) -> TriangleSetup:
    """Set up every triangle of one view for rasterization (see the module notes).

    Front faces are counter-clockwise in NDC (OpenGL); with ``cull_backfaces`` the others are
    dropped. A dummy invalid triangle is appended so that padded index lists can point at it.
    ``live`` (F,) marks the rows that hold a triangle (False: padding of a compacted list).
    ``homogeneous=False`` leaves the homogeneous form out (static): the same result when
    ``needs_homogeneous(pos)`` is False, and wrong otherwise (callers branch on it with a
    ``lax.cond``). The homogeneous form is computed for every triangle and used only by the few
    that cross the eye plane, a cost worth skipping.
    """
    # Work on per-corner (F,) arrays: purely elementwise code fuses into a few XLA kernels.
    corners = pos[faces]  # (F, 3, 4): one row gather per triangle
    x, y, z, w = ([corners[:, k, c] for k in range(3)] for c in range(4))
    finite = _all([jnp.isfinite(c) for c in x + y + z + w])
    outside = frustum_outside(x, y, z, w)

    wpos = _all([w[k] > 0 for k in range(3)])
    ws = [jnp.where(w[k] > 0, w[k], 1.0) for k in range(3)]
    X = [x[k] / ws[k] for k in range(3)]
    Y = [y[k] / ws[k] for k in range(3)]
    far_off = ~_all([(jnp.abs(X[k]) <= HOMOGENEOUS_LIMIT) & (jnp.abs(Y[k]) <= HOMOGENEOUS_LIMIT)
                     for k in range(3)])
    hom = (~wpos | far_off) if homogeneous else jnp.zeros_like(wpos)
    Xs = [jnp.where(hom, 0.0, X[k]) for k in range(3)]
    Ys = [jnp.where(hom, 0.0, Y[k]) for k in range(3)]
    Zs = [jnp.where(hom, 0.0, z[k] / ws[k]) for k in range(3)]

    sa, sb, sc, sza, szb, szc, area2 = _screen_form(Xs, Ys, Zs)
    if homogeneous:
        ha, hb, hc, hza, hzb, hzc, det = _homogeneous_form(x, y, z, w)
        front = jnp.where(hom, det > 0, area2 > 0)
        degenerate = jnp.where(hom, det == 0, area2 == 0)
    else:
        front, degenerate = area2 > 0, area2 == 0
    i0, j0, size, empty = _pixel_box(Xs, Ys, hom, height, width)

    valid = finite & ~outside & ~degenerate & ~empty
    if live is not None:
        valid = valid & live
    if cull_backfaces:
        valid = valid & front

    one = jnp.ones_like(ws[0])
    rw = [1.0 / ws[k] for k in range(3)]
    if homogeneous:
        sel = lambda hv, sv: jnp.where(hom, hv, sv)
        sel3 = lambda hv, sv: jnp.stack([sel(hv[i], sv[i]) for i in range(3)], axis=0)
        fields = [Xs[0], Ys[0], sel3(ha, sa), sel3(hb, sb), sel3(hc, sc),
                  sel(hza, sza), sel(hzb, szb), sel(hzc, szc), i0, j0, size,
                  sel3([one] * 3, rw), valid, hom]
    else:
        st = lambda v: jnp.stack(v, axis=0)
        fields = [Xs[0], Ys[0], st(sa), st(sb), st(sc), sza, szb, szc, i0, j0, size, st(rw), valid, hom]
    fields = [jnp.where(valid, f, jnp.zeros_like(f)) if f.dtype != jnp.bool_ else f for f in fields]
    # Appending the dummy also materialises every field: XLA:CPU would otherwise fuse (and so
    # repeat) the whole setup arithmetic into each consumer of each field (an optimisation
    # barrier does not stop it: the CPU pipeline removes barriers before fusion).
    pad = lambda f: jnp.concatenate([f, jnp.zeros(f.shape[:-1] + (1,), f.dtype)], axis=-1)
    return TriangleSetup(*[pad(f) for f in fields])


# corner k's successor and predecessor: edge function i belongs to the edge (nx[i], nn[i])
_NEXT = (1, 2, 0)
_PREV = (2, 0, 1)


def _screen_form(Xs, Ys, Zs):
    """Edge and depth functions of the screen-space form, relative to vertex 0, from the NDC
    corners (lists of three (F,) arrays): (sa, sb, sc) lists of three, (sza, szb, szc), and
    twice the signed NDC area (counter-clockwise > 0)."""
    nx, nn = _NEXT, _PREV
    a = [jnp.zeros_like(Xs[0]), Xs[1] - Xs[0], Xs[2] - Xs[0]]  # offsets of vertex k from vertex 0
    b = [jnp.zeros_like(Ys[0]), Ys[1] - Ys[0], Ys[2] - Ys[0]]
    area2 = a[1] * b[2] - a[2] * b[1]
    inv_area = 1.0 / jnp.where(area2 == 0, 1.0, area2)
    sa = [(b[nx[i]] - b[nn[i]]) * inv_area for i in range(3)]
    sb = [(a[nn[i]] - a[nx[i]]) * inv_area for i in range(3)]
    sc = [(a[nx[i]] * b[nn[i]] - a[nn[i]] * b[nx[i]]) * inv_area for i in range(3)]
    dz1, dz2 = Zs[1] - Zs[0], Zs[2] - Zs[0]
    sza = (dz1 * b[2] - dz2 * b[1]) * inv_area
    szb = (a[1] * dz2 - a[2] * dz1) * inv_area
    return sa, sb, sc, sza, szb, Zs[0], area2


def _homogeneous_form(x, y, z, w):
    """Edge and depth functions of the homogeneous form, l = M^-1 (X, Y, 1): the rows of M^-1 are
    cross(v_{i+1}, v_{i+2}) / det with v_k = (x_k, y_k, w_k). Returns (ha, hb, hc) lists of
    three, (hza, hzb, hzc) and det."""
    nx, nn = _NEXT, _PREV
    cx = [y[nx[i]] * w[nn[i]] - w[nx[i]] * y[nn[i]] for i in range(3)]
    cy = [w[nx[i]] * x[nn[i]] - x[nx[i]] * w[nn[i]] for i in range(3)]
    cw = [x[nx[i]] * y[nn[i]] - y[nx[i]] * x[nn[i]] for i in range(3)]
    det = x[0] * cx[0] + y[0] * cy[0] + w[0] * cw[0]
    inv_det = 1.0 / jnp.where(det == 0, 1.0, det)
    ha = [c * inv_det for c in cx]
    hb = [c * inv_det for c in cy]
    hc = [c * inv_det for c in cw]
    hza = z[0] * ha[0] + z[1] * ha[1] + z[2] * ha[2]
    hzb = z[0] * hb[0] + z[1] * hb[1] + z[2] * hb[2]
    hzc = z[0] * hc[0] + z[1] * hc[1] + z[2] * hc[2]
    return ha, hb, hc, hza, hzb, hzc, det


def _pixel_box(Xs, Ys, hom, height: int, width: int):
    """Bounding box of the pixel centres a triangle may cover (the full screen for the
    homogeneous form): first row i0, first column j0, larger side ``size`` and ``empty``."""
    def clampf(t):
        return jnp.clip(t, -2.0 * (height + width), 2.0 * (height + width))

    xmin = jnp.minimum(jnp.minimum(Xs[0], Xs[1]), Xs[2])
    xmax = jnp.maximum(jnp.maximum(Xs[0], Xs[1]), Xs[2])
    ymin = jnp.minimum(jnp.minimum(Ys[0], Ys[1]), Ys[2])
    ymax = jnp.maximum(jnp.maximum(Ys[0], Ys[1]), Ys[2])
    jmin = jnp.ceil(clampf((xmin + 1.0) * (0.5 * width) - 0.5)).astype(jnp.int32)
    jmax = jnp.floor(clampf((xmax + 1.0) * (0.5 * width) - 0.5)).astype(jnp.int32)
    imin = jnp.ceil(clampf((1.0 - ymax) * (0.5 * height) - 0.5)).astype(jnp.int32)
    imax = jnp.floor(clampf((1.0 - ymin) * (0.5 * height) - 0.5)).astype(jnp.int32)
    jmin, imin = jnp.maximum(jmin, 0), jnp.maximum(imin, 0)
    jmax, imax = jnp.minimum(jmax, width - 1), jnp.minimum(imax, height - 1)
    empty = (~hom) & ((jmax < jmin) | (imax < imin))
    size = jnp.maximum(jmax - jmin + 1, imax - imin + 1)
    size = jnp.where(hom, height * width + 1, size)
    return jnp.where(hom, 0, imin), jnp.where(hom, 0, jmin), size, empty


def _all(conds):
    out = conds[0]
    for c in conds[1:]:
        out = out & c
    return out
