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

from sculptjax.raster.clip import triangle_setup
from sculptjax.raster.compact import candidates

__all__ = ["WINDOWS", "RasterPlan", "default_plan", "raster_plan", "triangle_levels", "level_counts"]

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

    A sum of comparisons with the 13 windows (0.21 ms at F = 1e5; ``searchsorted`` took 1.23)."""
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


# Compaction pays when the candidates are at most this fraction of the triangles (measured in
# docs/raster.md: the pre-pass costs about as much as setting up 10-15 % of them).
COMPACT_MAX_FRACTION = 0.75


@partial(jax.jit, static_argnames=("cull_backfaces",))
def candidate_counts(pos, faces, cull_backfaces: bool = False):
    """(B,) number of compaction candidates (``compact.candidates``) of each view of pos (B, V, 4)."""
    return jax.vmap(lambda p: jnp.sum(candidates(p, faces, cull_backfaces), dtype=jnp.int32))(pos)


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
    from sculptjax.raster.rasterize import _check_inputs  # validation lives with the public op

    pos, faces_np, (h, w) = _check_inputs(pos_clip, faces, resolution)
    if pos.ndim == 2:
        pos = pos[None]
    counts = np.asarray(level_counts(pos, jnp.asarray(faces_np), h, w, cull_backfaces))
    peak = counts.max(axis=0)
    caps = tuple(_round_capacity(headroom * float(c)) for c in peak[:BIG])
    n_cand = float(np.asarray(candidate_counts(pos, jnp.asarray(faces_np), cull_backfaces)).max())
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
