"""Binning of triangles by screen size into static-capacity levels (the rasterizer's "plan").

Each triangle's screen bounding box (of the pixel centres it may cover) has a larger side s.
Level k holds triangles with s <= WINDOWS[k]; each of them is evaluated on a WINDOWS[k]^2 pixel
window anchored at its bounding box. A level has a static capacity (the ``RasterPlan``), so the
whole rasterizer has static shapes and compiles once per plan.

Overflow is never silent and never drops a triangle: triangles that do not fit in their level's
capacity spill into the next level (a bigger window covers a smaller box just as correctly), and
whatever spills out of the last level, like every triangle crossing the eye plane, goes to the
full-screen path, a ``lax.while_loop`` over chunks of ``big_chunk`` triangles whose trip count is
dynamic. Spilled triangles cost time, never correctness; their number is reported in
``Fragments.spilled`` so that a caller can grow the plan (``raster_plan`` / ``RasterPlan.merge``),
which is the only thing that re-compiles.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple, Tuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Int

from sculptjax.raster.clip import TriangleSetup, triangle_setup
from sculptjax.raster.compact import candidates
from sculptjax.raster.prefix import prefix_counts
from sculptjax.raster.validate import check_raster_inputs

__all__ = ["WINDOWS", "RasterPlan", "default_plan", "raster_plan", "triangle_levels", "level_counts", "plan_counts",
           "level_chunk", "level_lists"]

WINDOWS: Tuple[int, ...] = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 64, 128, 256)
BIG = len(WINDOWS)  # level index of the full-screen path


class RasterPlan(NamedTuple):
    """Static per-level capacities (number of triangles), the full-screen chunk size and the
    compaction capacity.

    ``capacities[k]`` triangles of bounding-box side <= ``WINDOWS[k]`` are rasterized on level k;
    a capacity of 0 removes the level from the compiled program. ``compact`` > 0: only that many
    triangles that can be visible are set up per pass (``compact.py``; more run in further
    passes, never dropped); 0 sets up all of them. Hashable: a static jit argument.
    """

    capacities: Tuple[int, ...]
    big_chunk: int = 4
    compact: int = 0

    def merge(self, other: "RasterPlan") -> "RasterPlan":
        """Element-wise maximum: a plan that covers both (compaction only if both compact)."""
        compact = max(self.compact, other.compact) if self.compact and other.compact else 0
        return RasterPlan(tuple(max(a, b) for a, b in zip(self.capacities, other.capacities)),
                          max(self.big_chunk, other.big_chunk), compact)

    def cost(self) -> int:
        """Number of pixel-triangle evaluations of the windowed levels (not the full-screen path)."""
        return sum(c * w * w for c, w in zip(self.capacities, WINDOWS))


def _round_capacity(n: float, bits: int = 3) -> int:
    """Round up to m * 2^e with m in 2^(bits-1)..2^bits - 1 (at most 2^(1-bits) above n, 25 % for
    bits = 3) so small changes keep the plan."""
    if n <= 0:
        return 0
    n = int(math.ceil(n))
    if n <= 8:
        return 8
    e = max(n.bit_length() - bits, 0)
    m = -(-n // (1 << e))
    return m << e


def triangle_levels(size: Int[Array, "F"], valid: Bool[Array, "F"]) -> Int[Array, "F"]:
    """Level of each triangle: the first window >= its box side, BIG beyond, -1 when invalid.

    A sum of comparisons with the 13 windows (faster than ``searchsorted`` on XLA:CPU)."""
    lvl = sum((size > wnd).astype(jnp.int32) for wnd in WINDOWS)
    return jnp.where(valid, lvl, -1)


@partial(jax.jit, static_argnames=("height", "width", "cull_backfaces"))
def level_counts(pos, faces, height: int, width: int, cull_backfaces: bool = False):
    """(B, len(WINDOWS) + 1) number of triangles per level for each view of pos (B, V, 4); invalid
    triangles are in none."""

    def one(p):
        s = triangle_setup(p, faces, height, width, cull_backfaces)
        lvl = triangle_levels(s.size[:-1], s.valid[:-1])
        return jnp.sum(lvl[:, None] == jnp.arange(BIG + 1)[None], axis=0)

    return jax.vmap(one)(pos)


# Compaction pays when the candidates are at most this fraction of the triangles (docs/raster.md:
# the pre-pass costs about as much as setting up a small fraction of them).
COMPACT_MAX_FRACTION = 0.75


@partial(jax.jit, static_argnames=("cull_backfaces",))
def candidate_counts(pos, faces, cull_backfaces: bool = False):
    """(B,) number of compaction candidates (``compact.candidates``) of each view of pos (B, V, 4)."""
    return jax.vmap(lambda p: jnp.sum(candidates(p, faces, cull_backfaces), dtype=jnp.int32))(pos)


@partial(jax.jit, static_argnames=("height", "width", "cull_backfaces"))
def plan_counts(pos, faces, height: int, width: int, cull_backfaces: bool = False):
    """``level_counts`` and ``candidate_counts`` of pos (B, V, 4) in one program (one compile)."""
    return (level_counts(pos, faces, height, width, cull_backfaces),
            candidate_counts(pos, faces, cull_backfaces))


def raster_plan(pos_clip, faces, resolution, *, cull_backfaces: bool = False,
                headroom: float = 1.25, big_chunk: int = 4, compact: bool = True,
                compact_headroom: float = 1.1) -> RasterPlan:
    """Measure the triangles of one or more views and return capacities that fit all of them.

    pos_clip: (V, 4) or (B, V, 4) clip positions (concrete arrays; this runs on the host);
    faces: (F, 3); resolution: int or (H, W). Capacities are ``headroom`` times the largest
    per-view count of each level, rounded up (see ``_round_capacity``), so that nearby cameras
    and small vertex motions reuse the same plan, hence the same compiled rasterizer. With
    ``compact``, the compaction capacity is ``compact_headroom`` times the largest number of
    candidates (``compact.candidates``), rounded up by at most 6 %, and used when it is at most
    COMPACT_MAX_FRACTION of the triangles. It is tighter than the level capacities because, unlike
    theirs, its size is work: every pass sets up that many triangles (a level's loop runs over
    what it holds). Exceeding it costs a second pass, never a triangle; measure the plan over all
    views of a sweep (a batched ``pos_clip``) to avoid that.
    """
    pos, faces_np, (h, w) = check_raster_inputs(pos_clip, faces, resolution)
    if pos.ndim == 2:
        pos = pos[None]
    counts, n_cand = (np.asarray(a) for a in plan_counts(pos, faces_np, h, w, cull_backfaces))
    peak = counts.max(axis=0)
    caps = tuple(_round_capacity(headroom * float(c)) for c in peak[:BIG])
    n_cand = float(n_cand.max())
    cand = _round_capacity(compact_headroom * n_cand, bits=5)
    use = compact and 0 < cand <= COMPACT_MAX_FRACTION * faces_np.shape[0]
    return RasterPlan(caps, big_chunk, cand if use else 0)


def default_plan(num_faces: int, height: int, width: int) -> RasterPlan:
    """A plan from static shapes only (for calls under jit where the data cannot be measured).

    Every level that a box of the image can reach holds all F triangles: a level's loop runs
    over the triangles it actually holds, so unused capacity costs index memory (4 bytes per
    triangle and level), not time, and nothing spills whatever the triangle sizes.
    """
    side = max(height, width)
    caps, prev = [], 0
    for wnd in WINDOWS:
        caps.append(_round_capacity(num_faces) if prev < side else 0)  # some box side in (prev, wnd]
        prev = wnd
    return RasterPlan(tuple(caps), 4)


# --------------------------------------------------------------------------- level lists
# Window slots (triangles x window pixels) per step of a level's loop. The loop runs over the
# triangles the level actually holds, so the plan's headroom costs index memory, not time.
_CHUNK_SLOTS = 1 << 18


def level_chunk(cap: int, wnd: int) -> int:
    """Triangles per loop step of a level with capacity ``cap`` and window side ``wnd``."""
    return max(1, min(cap, _CHUNK_SLOTS // (wnd * wnd)))


def level_lists(s: TriangleSetup, plan: RasterPlan):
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
    shape = [(level_chunk(plan.capacities[k], WINDOWS[k]), WINDOWS[k]) for k in active]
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
        chunk = level_chunk(cap, WINDOWS[k])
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
        chunk = level_chunk(cap, wnd)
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
