"""The z-buffer: visibility of one view's triangles, resolved by scatter-mins of depth keys.

Notation (one view): F triangles (Fs + 1 setup rows, the last a dummy), H x W pixels. Each
triangle of level k is evaluated on a WINDOWS[k]^2 pixel window, its edge and depth functions
stepped from the window's first pixel (``window_depths``); triangles on the full-screen path are
evaluated on every pixel (``full_screen_depths``). Depth and id are resolved together: a key is
an int64 whose upper 32 bits order as z/w and whose lower bits hold F - id (``depth_keys``), so
one scatter-min per window gives the nearest triangle, ties to the highest id, and
``decode_keys`` reads both back. int64 needs x64 mode, which ``visibility_pass`` switches on for
its key buffer only (docs/architecture.md).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from sculptjax.raster.binning import WINDOWS, RasterPlan, level_lists
from sculptjax.raster.clip import TriangleSetup, pixel_grid, pixel_ndc

__all__ = ["NO_KEY", "depth_keys", "decode_keys", "visibility_pass", "visibility"]


class _WindowTable(NamedTuple):
    """Per triangle, its edge and depth functions stepped from its bounding box's first pixel.

    f: (F+1, 12) float32 columns l_0..l_2 at the first pixel (-inf for invalid triangles, so no
       pixel passes the coverage test), their steps per column (3) and per row (3), then z/w at
       the first pixel and its column and row steps.
    ij: (F+1, 2) int32 row and column of the first pixel.
    """

    f: Float[Array, "F1 12"]
    ij: Int[Array, "F1 2"]


def _window_table(s: TriangleSetup, height: int, width: int) -> _WindowTable:
    """The affine edge and depth functions of every triangle in pixel-offset form (one view)."""
    X0, Y0 = pixel_ndc(s.i0, s.j0, height, width)
    u0, v0 = X0 - s.ox, Y0 - s.oy
    base = [jnp.where(s.valid, s.ea[k] * u0 + s.eb[k] * v0 + s.ec[k], -jnp.inf) for k in range(3)]
    z0 = s.za * u0 + s.zb * v0 + s.zc
    cols = (base + [s.ea[k] * (2.0 / width) for k in range(3)] + [s.eb[k] * (-2.0 / height) for k in range(3)]
            + [z0, s.za * (2.0 / width), s.zb * (-2.0 / height)])
    f = jnp.stack(cols, 1)  # rows: each level gathers a triangle's 12 values at once
    return _WindowTable(f, jnp.stack([s.i0, s.j0], 1))


def _window_depths(f: Float[Array, "N 12"], wnd: int) -> Float[Array, "N wnd wnd"]:
    """z/w of N triangles on their wnd x wnd windows, +inf on the pixels they do not cover.

    f: rows of ``_window_table``. The edge and depth functions are affine in the pixel offset
    (dy, dx) inside the window, so they are stepped from the window's first pixel: two
    multiply-adds per function and pixel. The rows are gathered once per level; computing them
    from the setup here would let XLA fuse that arithmetic into the per-pixel loop and repeat it
    for every pixel.
    """
    d = jnp.arange(wnd, dtype=jnp.float32)
    dy, dx = d[None, :, None], d[None, None, :]
    g = lambda c: f[:, c, None, None]
    l0, l1, l2 = (g(k) + dx * g(3 + k) + dy * g(6 + k) for k in range(3))
    zw = g(9) + dx * g(10) + dy * g(11)
    cover = (l0 >= 0) & (l1 >= 0) & (l2 >= 0) & (l0 + l1 + l2 > 0) & (zw >= -1) & (zw <= 1)
    return jnp.where(cover, zw, jnp.inf)


# Row scatter: update r is one window row, ``wnd`` consecutive pixels of the flattened buffer at
# a flat index, so a triangle takes ``wnd`` indices. XLA:CPU's scatter spends its time on index
# arithmetic per updated element, and a 1-D update window keeps that to a pointer increment:
# faster than one 2-D wnd x wnd window per triangle, or one index per pixel.
_ROW_SCATTER = jax.lax.ScatterDimensionNumbers(update_window_dims=(1,), inserted_window_dims=(),
                                               scatter_dims_to_operand_dims=(0,))
_IN_BOUNDS = jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS


NO_KEY = np.iinfo(np.int64).max


def depth_keys(zw, ids, F: int):
    """int64 keys ordered as (z/w, F - id): the minimum is the nearest triangle, ties to the
    highest id. z/w's float bits are mapped to a signed integer of the same order (negative
    floats have their magnitude bits flipped). Uncovered (+inf) gives NO_KEY. Needs x64 mode."""
    bits = jax.lax.bitcast_convert_type(zw, jnp.int32)
    mono = bits ^ ((bits >> 31) & 0x7FFFFFFF)
    key = (mono.astype(jnp.int64) << 32) | (F - ids).astype(jnp.int64)
    return jnp.where(zw < jnp.inf, key, NO_KEY)


def decode_keys(keys, F: int):
    """Inverse of ``depth_keys``: (int32 id, -1 where no key; float32 z/w, +inf there)."""
    mono = (keys >> 32).astype(jnp.int32)
    zw = jax.lax.bitcast_convert_type(mono ^ ((mono >> 31) & 0x7FFFFFFF), jnp.float32)
    hit = keys != NO_KEY
    tid = F - (keys & 0xFFFFFFFF).astype(jnp.int32)
    return jnp.where(hit, tid, -1), jnp.where(hit, zw, jnp.inf)


def _full_screen(t: _WindowTable, ids, height: int, width: int):
    """Depth of the triangles ``ids`` (C,) on every pixel: (C, H*W) z/w, +inf where uncovered.

    The same stepped edge and depth functions as the window levels (``_window_depths``), with
    offsets from each triangle's first pixel, so a triangle covers the same pixels on either
    path and its image does not depend on the plan.
    """
    i, j = pixel_grid(height, width)
    f, ij = t.f[ids], t.ij[ids]
    dy = (i[None] - ij[:, 0:1]).astype(jnp.float32)
    dx = (j[None] - ij[:, 1:2]).astype(jnp.float32)
    g = lambda c: f[:, c:c + 1]
    l0, l1, l2 = (g(k) + dx * g(3 + k) + dy * g(6 + k) for k in range(3))
    zw = g(9) + dx * g(10) + dy * g(11)
    cover = (l0 >= 0) & (l1 >= 0) & (l2 >= 0) & (l0 + l1 + l2 > 0) & (zw >= -1) & (zw <= 1)
    return jnp.where(cover, zw, jnp.inf)


def _scatter_levels(kbuf, table: _WindowTable, levels, ids, F: int, pitch: int):
    """Scatter-min the keys of every level's triangles into the flat key buffer (x64 mode), a
    ``while_loop`` over chunks of ``chunk`` triangles per level (padding points at the dummy).
    ids: (Fs+1,) int32 triangle id of every setup row for the keys, None for the row index."""
    for idx, steps, chunk, wnd in levels:
        def body(state, idx=idx, chunk=chunk, wnd=wnd):
            i, kb = state
            rows_ = jax.lax.dynamic_slice(idx, (i * chunk,), (chunk,))
            gid = rows_ if ids is None else ids[rows_]
            keys = depth_keys(_window_depths(table.f[rows_], wnd), gid[:, None, None], F)
            ij = table.ij[rows_]
            rows = (ij[:, 0:1] + jnp.arange(wnd, dtype=jnp.int32)[None]) * pitch + ij[:, 1:2]
            kb = jax.lax.scatter_min(kb, rows.reshape(-1, 1), keys.reshape(-1, wnd), _ROW_SCATTER,
                                     mode=_IN_BOUNDS)
            return i + 1, kb
        kbuf = jax.lax.while_loop(lambda st, steps=steps: st[0] < steps, body,
                                  (jnp.zeros((), jnp.int32), kbuf))[1]
    return kbuf


def _full_screen_keys(kbuf, table: _WindowTable, big, ids, F: int, height: int, width: int):
    """Scatter-min the keys of the full-screen triangles ``big`` into the (H + pad, pitch) key
    buffer (x64 mode), a ``while_loop`` over chunks: per chunk, the smallest key of its triangles
    on every image pixel. The same order as the window levels (nearer wins; equal z/w: the
    higher id). The loop carries the key buffer the levels already wrote, so when it makes no
    trip nothing more is materialised; merged as decoded id and z/w buffers after the levels,
    its (H*W,) loop state was paid on every call (docs/raster.md, design item 4)."""
    big_idx, n_big, chunk = big

    def body(state):
        k, kb = state
        rows_ = jax.lax.dynamic_slice(big_idx, (k * chunk,), (chunk,))
        gid = rows_ if ids is None else ids[rows_]
        keys = depth_keys(_full_screen(table, rows_, height, width), gid[:, None], F)
        # rows one by one: a reduction over the short chunk axis is a slow kernel on XLA:CPU
        kmin = keys[0]
        for c in range(1, chunk):
            kmin = jnp.minimum(kmin, keys[c])
        img = jnp.minimum(kb[:height, :width], kmin.reshape(height, width))
        zero = jnp.zeros((), jnp.int32)  # a Python 0 would be int64 here, and break vmap of grad
        return k + 1, jax.lax.dynamic_update_slice(kb, img, (zero, zero))

    return jax.lax.while_loop(lambda st: st[0] * chunk < n_big, body, (jnp.zeros((), jnp.int32), kbuf))[1]


def visibility_pass(s: TriangleSetup, ids, F: int, height: int, width: int, plan: RasterPlan, prev=None):
    """One setup's triangles into the z-buffer: ((H*W,) int32 ids, (H*W,) z/w, +inf where none,
    spilled). prev: the (ids, z/w) buffers of earlier passes to merge with, or None."""
    table = _window_table(s, height, width)
    levels, big, spilled = level_lists(s, plan)
    # The buffers extend past the image by the largest window, so that every window (anchored
    # at its triangle's first pixel, inside the image) lies in them; what lands in the margin is
    # cut off below, so no per-pixel bounds test is needed.
    pad = max([wnd for cap, wnd in zip(plan.capacities, WINDOWS) if cap] + [0])
    pitch = width + pad  # row length of the key buffer, flattened
    # One scatter-min of 64-bit keys (depth bits above, F - id below) resolves depth and id
    # together; int64 needs x64 mode, which is switched on for this part of the trace only
    # (only array code: helpers with Python scalars traced in x64 broke vmap of grad).
    with jax.enable_x64(True):
        kbuf = jnp.full((height + pad, pitch), NO_KEY, jnp.int64)
        if prev is not None:
            kbuf = kbuf.at[:height, :width].set(depth_keys(prev[1], prev[0], F).reshape(height, width))
        kbuf = _scatter_levels(kbuf.reshape(-1), table, levels, ids, F, pitch)
        kbuf = _full_screen_keys(kbuf.reshape(height + pad, pitch), table, big, ids, F, height, width)
        idbuf, zbuf = decode_keys(kbuf[:height, :width], F)
    return idbuf.reshape(-1), zbuf.reshape(-1), spilled


def visibility(s: TriangleSetup, height: int, width: int, plan: RasterPlan, ids=None, num_ids=None,
                more_passes=None):
    """Triangle id and z/w per pixel of one view: ((H*W,) int32, (H*W,) float32, spilled).

    s: the view's triangle setup (Fs + 1 rows). ids: (Fs+1,) int32 triangle id of every row (the
    original ids of a compacted list, ``compact``), None for the row index; num_ids: how many ids
    there are (F). more_passes: None, or (n, fn) with fn(p) -> (setup, ids) of pass p = 1..n
    (traced value n): further triangles merged into the same z-buffer (compaction overflow).
    """
    F = s.ox.shape[0] - 1 if ids is None else int(num_ids)
    idbuf, zbuf, spilled = visibility_pass(s, ids, F, height, width, plan)
    if more_passes is not None:
        n_more, pass_fn = more_passes

        def body(state):
            p, ib, zb, sp = state
            s_p, ids_p = pass_fn(p)
            ib, zb, sp_p = visibility_pass(jax.lax.stop_gradient(s_p), ids_p, F, height, width, plan, (ib, zb))
            return p + 1, ib, zb, sp + sp_p
        _, idbuf, zbuf, spilled = jax.lax.while_loop(lambda st: st[0] <= n_more, body,
                                                     (jnp.ones((), jnp.int32), idbuf, zbuf, spilled))
    zbuf = jnp.where(idbuf >= 0, zbuf, 0.0)
    return idbuf, zbuf, spilled
