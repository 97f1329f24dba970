"""``rasterize``: per-pixel triangle id, perspective-correct barycentrics and z/w (nvdiffrast's op).

Notation: B views, V vertices, F triangles, H x W pixels; pos_clip (B, V, 4) homogeneous clip
coordinates (what ``Camera.to_clip`` returns; UV-space baking passes (2u-1, 2v-1, 0, 1)).

Algorithm (Laine et al. 2020 compute the same outputs with the GPU rasterizer; here it is pure JAX
with static shapes):
0. With a plan's ``compact`` capacity (back faces culled), only the candidate triangles are set
   up, in passes of that many (``compact``); they keep their original ids.
1. Triangle setup (``clip.triangle_setup``): culling, 2D-homogeneous near-plane handling, affine
   edge and depth functions, pixel bounding boxes.
2. Binning by bounding-box size into levels of fixed capacity (``binning``); each triangle of level
   k is evaluated on a WINDOWS[k]^2 pixel window (its edge and depth functions stepped from the
   window's first pixel); the z-buffer and the id buffer are resolved together by window
   scatter-mins of int64 keys (z/w bits above, F - id below; one index per triangle, the window
   is the update). Each level loops over the triangles it actually holds in chunks (a
   ``while_loop`` with a dynamic trip count), so its static capacity bounds memory, not time.
3. Triangles crossing the eye plane, or spilling out of the last level, run on the full-screen
   path (a ``while_loop`` over chunks), merged into the same z-buffer.
4. Barycentrics are computed per pixel from the winning triangle's edge functions (the setup of
   step 1, gathered as 11 scalars per pixel; differentiable with respect to ``pos_clip``;
   visibility itself is not, as in nvdiffrast).

Work is proportional to the sum over triangles of their window areas, never pixels x triangles.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from sculptjax.errors import InputError
from sculptjax.raster.binning import BIG, WINDOWS, RasterPlan, default_plan, raster_plan, triangle_levels
from sculptjax.raster.clip import (TriangleSetup, needs_homogeneous, pixel_grid, pixel_grid_ndc, pixel_ndc,
                                   triangle_setup)
from sculptjax.raster.compact import compaction, pass_setup, pass_slots
from sculptjax.raster.prefix import prefix_counts

__all__ = ["Fragments", "rasterize", "MAX_RESOLUTION"]

MAX_RESOLUTION = 8192  # largest image side accepted by rasterize


class Fragments(NamedTuple):
    """Rasterizer output for B views (leading axis; absent when a single view was given).

    Fields:
        tri_id: (B, H, W) int32 index of the visible triangle, -1 where no triangle covers the pixel.
        bary: (B, H, W, 3) float32 perspective-correct barycentrics of that triangle's corners
            (0 on background); differentiable with respect to pos_clip.
        zw: (B, H, W) float32 clip-space z/w (NDC depth in [-1, 1]) of the visible surface, 0 on
            background.
        bary_db: (B, H, W, 3, 2) derivatives of ``bary`` with respect to the pixel coordinates
            (d/dx along columns, d/dy down the rows), or None unless ``derivatives=True``.
        spilled: (B,) int32 number of triangles that did not fit their level's capacity in the
            plan and ran on a bigger window or the full-screen path, plus the compaction
            candidates beyond ``plan.compact`` that ran in further passes (correct, only slower).
    """

    tri_id: Int[Array, "*B H W"]
    bary: Float[Array, "*B H W 3"]
    zw: Float[Array, "*B H W"]
    bary_db: Optional[Float[Array, "*B H W 3 2"]]
    spilled: Int[Array, "*B"]


# --------------------------------------------------------------------------- validation
def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _check_resolution(resolution):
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


def _check_inputs(pos_clip, faces, resolution):
    """Validate on the host where the values are concrete; returns (pos, faces, (H, W))."""
    hw = _check_resolution(resolution)
    pos = jnp.asarray(pos_clip)
    if pos.ndim not in (2, 3) or pos.shape[-1] != 4:
        raise InputError(f"pos_clip must have shape (V, 4) or (B, V, 4), got {pos.shape}")
    if not jnp.issubdtype(pos.dtype, jnp.floating):
        raise InputError(f"pos_clip must be floating point, got {pos.dtype}")
    if _is_concrete(pos_clip) and not np.isfinite(np.asarray(pos_clip)).all():
        bad = np.argwhere(~np.isfinite(np.asarray(pos)))[0]
        raise InputError(f"pos_clip contains NaN or inf (first at index {tuple(int(b) for b in bad)})")
    if _is_concrete(faces):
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


# --------------------------------------------------------------------------- visibility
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


# Window slots (triangles x window pixels) per step of a level's loop. The loop runs over the
# triangles the level actually holds, so the plan's headroom costs index memory, not time.
_CHUNK_SLOTS = 1 << 18


def _level_chunk(cap: int, wnd: int) -> int:
    """Triangles per loop step of a level with capacity ``cap`` and window side ``wnd``."""
    return max(1, min(cap, _CHUNK_SLOTS // (wnd * wnd)))


# Row scatter: update r is one window row, ``wnd`` consecutive pixels of the flattened buffer at
# a flat index, so a triangle takes ``wnd`` indices. XLA:CPU's scatter spends its time on index
# arithmetic per updated element, and a 1-D update window keeps that to a pointer increment:
# 1.05 vs 3.4 ns per slot for 12 x 12 windows, 1.06 vs 1.9 for 8 x 8, 1.9 vs 3.2 for 6 x 6, than
# one 2-D wnd x wnd window per triangle (int32 or int64 keys alike; 2-core CPU). The flat
# scatter with one index per pixel took ~5.8 ns.
_ROW_SCATTER = jax.lax.ScatterDimensionNumbers(update_window_dims=(1,), inserted_window_dims=(),
                                               scatter_dims_to_operand_dims=(0,))
_IN_BOUNDS = jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS


_NO_KEY = np.iinfo(np.int64).max


def _depth_keys(zw, ids, F: int):
    """int64 keys ordered as (z/w, F - id): the minimum is the nearest triangle, ties to the
    highest id. z/w's float bits are mapped to a signed integer of the same order (negative
    floats have their magnitude bits flipped). Uncovered (+inf) gives _NO_KEY. Needs x64 mode."""
    bits = jax.lax.bitcast_convert_type(zw, jnp.int32)
    mono = bits ^ ((bits >> 31) & 0x7FFFFFFF)
    key = (mono.astype(jnp.int64) << 32) | (F - ids).astype(jnp.int64)
    return jnp.where(zw < jnp.inf, key, _NO_KEY)


def _decode_keys(keys, F: int):
    """Inverse of ``_depth_keys``: (int32 id, -1 where no key; float32 z/w, +inf there)."""
    mono = (keys >> 32).astype(jnp.int32)
    zw = jax.lax.bitcast_convert_type(mono ^ ((mono >> 31) & 0x7FFFFFFF), jnp.float32)
    hit = keys != _NO_KEY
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


def _level_lists(s: TriangleSetup, plan: RasterPlan):
    """Static-size index lists of the setup rows each level holds, and the full-screen list.

    Returns (levels, big, spilled): levels [(idx, steps, chunk, wnd)] of the levels with a
    capacity (indices padded with the dummy row, steps the dynamic trip count); big (idx, count,
    chunk) of the full-screen path (homogeneous triangles and what spilled out of the last level).
    Where every level's triangles fit its capacity (the case a measured plan is made for), all
    lists come from one set of prefix counts and one scatter; otherwise (a ``lax.cond``) from
    the level-by-level spill chain of ``_level_lists_spilling``, which gives the same lists when
    nothing spills.
    """
    lvl = triangle_levels(s.size, s.valid)
    active = [k for k, cap in enumerate(plan.capacities) if cap]
    big_chunk = max(int(plan.big_chunk), 1)
    shape = [(_level_chunk(plan.capacities[k], WINDOWS[k]), WINDOWS[k]) for k in active]
    fits, fast = _level_lists_direct(lvl, plan, active)
    arrays = jax.lax.cond(fits, lambda: fast, lambda: _level_lists_spilling(lvl, plan, active))
    idxs, steps, big_idx, n_big, spilled = arrays
    levels = [(i, st, chunk, wnd) for i, st, (chunk, wnd) in zip(idxs, steps, shape)]
    return levels, (big_idx, n_big, big_chunk), spilled


def _level_lists_direct(lvl, plan: RasterPlan, active):
    """The lists when nothing exceeds a capacity: (fits, arrays as ``_level_lists_spilling``)."""
    Fs = lvl.shape[0] - 1
    big_chunk = max(int(plan.big_chunk), 1)
    # A level with capacity 0 passes its triangles on to the next level that has one.
    target = np.array([next((a for a in active if a >= k), BIG) for k in range(BIG)] + [BIG, -1],
                      np.int32)
    tgt = jnp.asarray(target)[jnp.where(lvl < 0, BIG + 1, lvl)]
    rows = active + [BIG]
    masks = jnp.stack([tgt == k for k in rows])
    pref = prefix_counts(masks)
    counts = pref[:, -1]
    sizes, steps = [], []
    for i, k in enumerate(active):
        cap = plan.capacities[k]
        chunk = _level_chunk(cap, WINDOWS[k])
        sizes.append(-(-cap // chunk) * chunk)
        steps.append(-(-jnp.minimum(counts[i], cap) // chunk))
    sizes.append(Fs + 1)
    offs = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int32)
    room = np.array([plan.capacities[k] for k in active] + [Fs + 1], np.int32)
    slot = pref - 1
    # every triangle is in at most one row; rows summed one by one (a reduction over the short
    # axis is a slow kernel on XLA:CPU)
    here = [jnp.where(masks[i] & (slot[i] < int(room[i])), slot[i] + int(offs[i]) + 1, 0)
            for i in range(len(rows))]
    dest = sum(here[1:], here[0]) - 1
    dest = jnp.where(dest < 0, int(offs[-1]), dest)
    buf = jnp.full((int(offs[-1]),), Fs, jnp.int32).at[dest].set(
        jnp.arange(Fs + 1, dtype=jnp.int32), mode="drop")
    idxs = [buf[int(offs[i]):int(offs[i + 1])] for i in range(len(active))]
    big_idx = jnp.concatenate([buf[int(offs[-2]):], jnp.full((big_chunk,), Fs, jnp.int32)])
    fits = jnp.all(counts[:-1] <= room[:-1])
    spilled = jnp.sum((lvl >= 0) & (tgt != lvl), dtype=jnp.int32)
    return fits, (idxs, steps, big_idx, counts[-1], spilled)


def _level_lists_spilling(lvl, plan: RasterPlan, active):
    """The lists level by level: what exceeds a level's capacity spills into the next level (a
    larger window is just as exact) and from the last one to the full-screen path."""
    Fs = lvl.shape[0] - 1
    spill = jnp.zeros((Fs + 1,), bool)
    spilled = jnp.zeros((), jnp.int32)
    idxs, steps = [], []
    for k, (cap, wnd) in enumerate(zip(plan.capacities, WINDOWS)):
        cand = (lvl == k) | spill
        if cap == 0:
            spill = cand
            continue
        # one prefix sum gives both the capacity test and each selected triangle's slot
        slot = jnp.cumsum(cand, dtype=jnp.int32) - 1
        sel = cand & (slot < cap)
        spill = cand & ~sel
        spilled = spilled + jnp.sum(sel & (lvl != k), dtype=jnp.int32)
        chunk = _level_chunk(cap, wnd)
        size = -(-cap // chunk) * chunk
        idxs.append(jnp.full((size,), Fs, jnp.int32).at[jnp.where(sel, slot, size)].set(
            jnp.arange(Fs + 1, dtype=jnp.int32), mode="drop"))
        steps.append(-(-jnp.minimum(slot[-1] + 1, cap) // chunk))
    cand = (lvl == BIG) | spill
    spilled = spilled + jnp.sum(cand & (lvl != BIG), dtype=jnp.int32)
    big_chunk = max(int(plan.big_chunk), 1)
    (big_idx,) = jnp.nonzero(cand, size=Fs + 1, fill_value=Fs)
    big_idx = jnp.concatenate([big_idx.astype(jnp.int32), jnp.full((big_chunk,), Fs, jnp.int32)])
    return idxs, steps, big_idx, jnp.sum(cand, dtype=jnp.int32), spilled


def _scatter_levels(kbuf, table: _WindowTable, levels, ids, F: int, pitch: int):
    """Scatter-min the keys of every level's triangles into the flat key buffer (x64 mode), a
    ``while_loop`` over chunks of ``chunk`` triangles per level (padding points at the dummy).
    ids: (Fs+1,) int32 triangle id of every setup row for the keys, None for the row index."""
    for idx, steps, chunk, wnd in levels:
        def body(state, idx=idx, chunk=chunk, wnd=wnd):
            i, kb = state
            rows_ = jax.lax.dynamic_slice(idx, (i * chunk,), (chunk,))
            gid = rows_ if ids is None else ids[rows_]
            keys = _depth_keys(_window_depths(table.f[rows_], wnd), gid[:, None, None], F)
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
        keys = _depth_keys(_full_screen(table, rows_, height, width), gid[:, None], F)
        # rows one by one: a reduction over the short chunk axis is a slow kernel on XLA:CPU
        kmin = keys[0]
        for c in range(1, chunk):
            kmin = jnp.minimum(kmin, keys[c])
        img = jnp.minimum(kb[:height, :width], kmin.reshape(height, width))
        zero = jnp.zeros((), jnp.int32)  # a Python 0 would be int64 here, and break vmap of grad
        return k + 1, jax.lax.dynamic_update_slice(kb, img, (zero, zero))

    return jax.lax.while_loop(lambda st: st[0] * chunk < n_big, body, (jnp.zeros((), jnp.int32), kbuf))[1]


def _visibility_pass(s: TriangleSetup, ids, F: int, height: int, width: int, plan: RasterPlan, prev=None):
    """One setup's triangles into the z-buffer: ((H*W,) int32 ids, (H*W,) z/w, +inf where none,
    spilled). prev: the (ids, z/w) buffers of earlier passes to merge with, or None."""
    table = _window_table(s, height, width)
    levels, big, spilled = _level_lists(s, plan)
    # The buffers extend past the image by the largest window, so that every window (anchored
    # at its triangle's first pixel, inside the image) lies in them; what lands in the margin is
    # cut off below, so no per-pixel bounds test is needed.
    pad = max([wnd for cap, wnd in zip(plan.capacities, WINDOWS) if cap] + [0])
    pitch = width + pad  # row length of the key buffer, flattened
    # One scatter-min of 64-bit keys (depth bits above, F - id below) resolves depth and id
    # together; int64 needs x64 mode, which is switched on for this part of the trace only
    # (only array code: helpers with Python scalars traced in x64 broke vmap of grad).
    with jax.enable_x64(True):
        kbuf = jnp.full((height + pad, pitch), _NO_KEY, jnp.int64)
        if prev is not None:
            kbuf = kbuf.at[:height, :width].set(_depth_keys(prev[1], prev[0], F).reshape(height, width))
        kbuf = _scatter_levels(kbuf.reshape(-1), table, levels, ids, F, pitch)
        kbuf = _full_screen_keys(kbuf.reshape(height + pad, pitch), table, big, ids, F, height, width)
        idbuf, zbuf = _decode_keys(kbuf[:height, :width], F)
    return idbuf.reshape(-1), zbuf.reshape(-1), spilled


def _visibility(s: TriangleSetup, height: int, width: int, plan: RasterPlan, ids=None, num_ids=None,
                more_passes=None):
    """Triangle id and z/w per pixel of one view: ((H*W,) int32, (H*W,) float32, spilled).

    s: the view's triangle setup (Fs + 1 rows). ids: (Fs+1,) int32 triangle id of every row (the
    original ids of a compacted list, ``compact``), None for the row index; num_ids: how many ids
    there are (F). more_passes: None, or (n, fn) with fn(p) -> (setup, ids) of pass p = 1..n
    (traced value n): further triangles merged into the same z-buffer (compaction overflow).
    """
    F = s.ox.shape[0] - 1 if ids is None else int(num_ids)
    idbuf, zbuf, spilled = _visibility_pass(s, ids, F, height, width, plan)
    if more_passes is not None:
        n_more, pass_fn = more_passes

        def body(state):
            p, ib, zb, sp = state
            s_p, ids_p = pass_fn(p)
            ib, zb, sp_p = _visibility_pass(jax.lax.stop_gradient(s_p), ids_p, F, height, width, plan, (ib, zb))
            return p + 1, ib, zb, sp + sp_p
        _, idbuf, zbuf, spilled = jax.lax.while_loop(lambda st: st[0] <= n_more, body,
                                                     (jnp.ones((), jnp.int32), idbuf, zbuf, spilled))
    zbuf = jnp.where(idbuf >= 0, zbuf, 0.0)
    return idbuf, zbuf, spilled


# --------------------------------------------------------------------------- barycentrics
def _bary_table(s: TriangleSetup) -> Float[Array, "11 F1"]:
    """Per triangle, what its barycentrics at a pixel need, one row per quantity: ox, oy, then
    rw_k ea_k, rw_k eb_k, rw_k ec_k for each corner k (the weighted edge function's plane)."""
    return jnp.concatenate([s.ox[None], s.oy[None], s.rw * s.ea, s.rw * s.eb, s.rw * s.ec], axis=0)


def _bary_at(c, X: Float[Array, "N"], Y: Float[Array, "N"]) -> Float[Array, "N 3"]:
    """Perspective-correct barycentrics b_k = l_k rw_k / sum_i l_i rw_i at NDC points (X, Y).

    c: the 11 quantities of ``_bary_table`` gathered per point, each (N,). l_k are the edge
    functions the visibility test used (screen-space barycentrics relative to the first corner,
    or the homogeneous l = M^-1 (X, Y, 1)), so b >= 0 on the pixels the triangle was found to
    cover, up to rounding. l_k rw_k is affine in (X, Y), so the table holds its plane.
    """
    u, v = X - c[0], Y - c[1]
    t = [c[2 + k] * u + c[5 + k] * v + c[8 + k] for k in range(3)]
    den = t[0] + t[1] + t[2]
    # one reciprocal per point: XLA:CPU then computes it in a pass of its own, where the
    # quotients made every output element recompute all three planes
    inv = 1.0 / jnp.where(den == 0, 1.0, den)
    return jnp.stack([tk * inv for tk in t], axis=1)


def _barycentrics(table: Float[Array, "11 F1"], tri_id, height: int, width: int, derivatives: bool):
    """(H, W, 3) barycentrics (and optionally (H, W, 3, 2) pixel derivatives) of one view.

    table: ``_bary_table`` of the view's triangle setup (differentiable in the clip positions).
    Per pixel, 11 scalar gathers from the table's rows: XLA:CPU fuses those into the arithmetic,
    where one gather of a 14-value row per pixel was a separate, ~4x slower pass (the whole
    function 30.5 -> 7.7 ms at 1024^2). Gathering the triangle's setup, not its clip corners,
    saves re-deriving the edge functions per pixel (247 -> 222 ms for ``rasterize`` in 2026).
    """
    if derivatives:
        # three passes read the pixel coordinates: from a materialised divmod they are computed
        # once (`rasterize` UV 1024^2 with derivatives 0.93x the time of 2-D iotas)
        i, j = jnp.divmod(jnp.arange(height * width, dtype=jnp.int32), width)
        X, Y = pixel_ndc(i, j, height, width)
    else:  # one pass: iotas fused into it (0.93-0.97x the time of the divmod)
        X, Y = pixel_grid_ndc(height, width)
    tid = tri_id.reshape(-1)
    hit = (tid >= 0)[:, None]
    t = jnp.maximum(tid, 0)  # < F + 1 always
    c = [row.at[t].get(mode="promise_in_bounds") for row in table]
    bary = jnp.where(hit, _bary_at(c, X, Y), 0.0).reshape(height, width, 3)
    if not derivatives:
        return bary, None
    ones = jnp.ones_like(X)
    _, dbx = jax.jvp(lambda X_: _bary_at(c, X_, Y), (X,), (ones,))
    _, dby = jax.jvp(lambda Y_: _bary_at(c, X, Y_), (Y,), (ones,))
    db = jnp.stack([dbx * (2.0 / width), dby * (-2.0 / height)], -1)
    db = jnp.where(hit[..., None], db, 0.0).reshape(height, width, 3, 2)
    return bary, db


def _per_view_tables(tables, pos: Float[Array, "B V 4"]):
    """``tables(p, homogeneous)`` of every view (vmapped), without the homogeneous form unless
    some view needs it (``needs_homogeneous``; a ``lax.cond`` on all views at once, since under
    ``vmap`` a cond would run both branches)."""
    flat = ~jnp.any(jax.vmap(needs_homogeneous)(pos))
    return jax.lax.cond(flat, lambda: jax.vmap(partial(tables, hom=False))(pos),
                        lambda: jax.vmap(partial(tables, hom=True))(pos))


@partial(jax.jit, static_argnames=("height", "width", "plan", "cull_backfaces", "derivatives"))
def _rasterize_jit(pos, faces, height, width, plan, cull_backfaces, derivatives):
    # A single (V, 4) view gains and loses its views axis here, in the compiled program: the
    # slicing dispatches on the host took ~3 ms per call.
    single = pos.ndim == 2
    pos = pos[None] if single else pos
    # The setup of every view is computed before the loop over views, so that inside it the
    # per-pixel gathers read materialised setup fields: XLA:CPU otherwise fuses the setup into
    # the gather and recomputes it for every gathered value (that gather took 290 ms at 1024^2
    # in a profile, 12 ms now).
    F, cap = faces.shape[0], plan.compact
    full_setup = lambda p, hom=True: triangle_setup(p, faces, height, width, cull_backfaces, homogeneous=hom)
    if 0 < cap < F:  # compaction (compact.py): pass 0 of the candidates is set up here
        def tables(p, hom):
            comp = compaction(p, faces, cull_backfaces)
            return (p, comp) + pass_setup(p, faces, comp, 0, cap, height, width, cull_backfaces, hom)
    else:
        tables = lambda p, hom: (p, None, full_setup(p, hom), None)

    def one(args):
        p, comp, s, ids = args
        more = None
        if comp is not None:
            more = ((comp.count - 1) // cap,
                    lambda q: pass_setup(p, faces, comp, q, cap, height, width, cull_backfaces))
        tid, zw, spilled = _visibility(jax.lax.stop_gradient(s), height, width, plan, ids, F, more)
        tid = tid.reshape(height, width)
        if comp is None:
            bary, db = _barycentrics(_bary_table(s), tid, height, width, derivatives)
        else:
            spilled = spilled + jnp.maximum(comp.count - cap, 0)
            slots, overflow = pass_slots(comp, tid, cap)
            # a visible triangle outside pass 0: its barycentrics from the setup of all of them
            bary, db = jax.lax.cond(
                overflow, lambda: _barycentrics(_bary_table(full_setup(p)), tid, height, width, derivatives),
                lambda: _barycentrics(_bary_table(s), slots, height, width, derivatives))
        return Fragments(tid, bary, zw.reshape(height, width), db, spilled)

    # views one after another (lax.map), not vmap: batching the scatters of the z-buffer made
    # XLA:CPU's rasterizer ~1.5x slower even for a single view
    frags = jax.lax.map(one, _per_view_tables(tables, pos))
    return jax.tree_util.tree_map(lambda a: a[0], frags) if single else frags


def rasterize(pos_clip: Float[Array, "*B V 4"], faces: Int[Array, "F 3"], resolution, *,
              plan: Optional[RasterPlan] = None, cull_backfaces: bool = False,
              derivatives: bool = False) -> Fragments:
    """Rasterize triangles given in clip space (nvdiffrast's ``rasterize``).

    Args:
        pos_clip: (V, 4) or (B, V, 4) homogeneous clip positions; a leading axis batches views.
        faces: (F, 3) int vertex indices; counter-clockwise in NDC is front-facing.
        resolution: int or (H, W), static (1..MAX_RESOLUTION per side).
        plan: level capacities (``raster_plan``); measured from the data when None and the inputs
            are concrete, else ``default_plan(F, H, W)``. Keep one plan fixed across a camera or
            vertex sweep and nothing re-compiles.
        cull_backfaces: drop clockwise (back-facing) triangles.
        derivatives: also return ``bary_db`` (needed by mip-mapped ``texture``).

    Returns:
        Fragments (see its docstring); views axis present iff pos_clip had one. Row 0 is the
        top of the image; pixel (i, j) samples NDC ((2j+1)/W - 1, 1 - (2i+1)/H).
    """
    pos, faces_c, (h, w) = _check_inputs(pos_clip, faces, resolution)
    if plan is None:
        if _is_concrete(pos_clip) and _is_concrete(faces):
            plan = raster_plan(pos, faces_c, (h, w), cull_backfaces=cull_backfaces)
        else:
            plan = default_plan(int(faces_c.shape[0]), h, w)
    elif not isinstance(plan, RasterPlan) or len(plan.capacities) != len(WINDOWS):
        raise InputError(f"plan must be a RasterPlan with {len(WINDOWS)} capacities, got {plan!r}")
    return _rasterize_jit(pos, jnp.asarray(faces_c), h, w, plan, bool(cull_backfaces), bool(derivatives))
