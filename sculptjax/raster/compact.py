"""Compaction of the triangles that can be visible, before their full setup (a plan's ``compact``).

Notation (one view): F triangles, C = ``RasterPlan.compact`` (the capacity of one pass).

Setting a triangle up (edge and depth planes, window table, binning, attribute planes) is a
dozen memory-bound passes over all F triangles, and with back faces culled most of that work is
for triangles that are then dropped (the back half of a closed mesh and more). With C > 0, each view first computes
a cheap test of which triangles can be visible (``candidates``: one fused pass over the corners),
ranks the triangles that pass in their original order (one prefix sum) and sets up the first C
of them, pass 0; the setup then drops whatever else it drops (degenerate, empty boxes). A
triangle keeps its original id in the z-buffer keys, so the image, ties included, is the one the
uncompacted rasterizer gives.

Overflow (more than C candidates, e.g. a camera sweep far from the view the plan was measured
for) never drops a triangle: the visibility runs further passes of C candidates (``pass_setup``
with p = 1, 2, ..., a ``while_loop`` whose trip count is zero otherwise), and the attributes of
the pixels they win are taken from the setup of all F triangles (a ``lax.cond``, taken only
then). It costs time, and is counted in ``Fragments.spilled``.
"""

from __future__ import annotations

from typing import NamedTuple, Tuple

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from sculptjax.raster.clip import TriangleSetup, frustum_outside, triangle_setup
from sculptjax.raster.prefix import prefix_counts

__all__ = ["Compaction", "candidates", "compaction", "pass_setup", "pass_slots", "FACING_MARGIN"]


class Compaction(NamedTuple):
    """The candidates of one view: keep (F,) bool, rank (F,) int32 position among them (valid
    where keep), count () int32 their number."""

    keep: Bool[Array, "F"]
    rank: Int[Array, "F"]
    count: Int[Array, ""]


# Relative margin of the facing test: a triangle within it of edge-on stays a candidate, so that
# rounding never drops one the setup would keep (float32 rounding of det is ~1e-6 of its terms).
FACING_MARGIN = 1e-4


def candidates(pos: Float[Array, "V 4"], faces: Int[Array, "F 3"], cull_backfaces: bool) -> Bool[Array, "F"]:
    """Triangles that can be visible: not outside one clip plane and, with culling, not clearly
    back-facing. A superset of ``triangle_setup(...).valid`` (which decides for the candidates).

    Facing from the clip positions without a division: det[v_0; v_1; v_2] of the (x, y, w) rows
    is w_0 w_1 w_2 times the NDC area, so for w > 0 it has the sign of the screen-space test,
    and it is the homogeneous form's test itself (``clip``). No divisions or bounding boxes:
    XLA fuses the whole test into one pass over the corners (an empty-box test as well would
    cost more than the few candidates it removes).
    """
    c = pos[faces]  # (F, 3, 4)
    x, y, z, w = ([c[:, k, i] for k in range(3)] for i in range(4))
    keep = ~frustum_outside(x, y, z, w)
    if cull_backfaces:
        t = [x[0] * (y[1] * w[2] - w[1] * y[2]), y[0] * (w[1] * x[2] - x[1] * w[2]),
             w[0] * (x[1] * y[2] - y[1] * x[2])]
        det = t[0] + t[1] + t[2]
        keep = keep & (det >= -FACING_MARGIN * (jnp.abs(t[0]) + jnp.abs(t[1]) + jnp.abs(t[2])))
    return keep


def compaction(pos: Float[Array, "V 4"], faces: Int[Array, "F 3"], cull_backfaces: bool) -> Compaction:
    """The candidates of one view (``candidates``) and their ranks."""
    keep = candidates(pos, faces, cull_backfaces)
    rank = prefix_counts(keep[None])[0] - 1
    return Compaction(keep, rank, rank[-1] + 1)


def pass_setup(pos: Float[Array, "V 4"], faces: Int[Array, "F 3"], comp: Compaction, p, capacity: int,
               height: int, width: int, cull_backfaces: bool,
               homogeneous: bool = True) -> Tuple[TriangleSetup, Int[Array, "C1"]]:
    """Setup of the candidates of rank p C .. (p + 1) C - 1 in their order: (C + 1 rows, the last
    the dummy), and the original id of every row, (C + 1,) int32 (F for padding and the dummy).
    ``homogeneous``: as in ``triangle_setup``."""
    F = faces.shape[0]
    slot = comp.rank - p * capacity
    here = comp.keep & (slot >= 0) & (slot < capacity)
    ids = jnp.full((capacity,), F, jnp.int32).at[jnp.where(here, slot, capacity)].set(
        jnp.arange(F, dtype=jnp.int32), mode="drop")
    s = triangle_setup(pos, faces[jnp.minimum(ids, F - 1)], height, width, cull_backfaces, live=ids < F,
                       homogeneous=homogeneous)
    return s, jnp.concatenate([ids, jnp.full((1,), F, jnp.int32)])


def pass_slots(comp: Compaction, tri_id: Int[Array, "*S"],
               capacity: int) -> Tuple[Int[Array, "*S"], Bool[Array, ""]]:
    """Row of pass 0's setup of every visible triangle id (-1 stays -1) and whether some visible
    triangle is not in pass 0 (then its attributes need the uncompacted setup; its row here is
    the dummy's, C)."""
    hit = tri_id >= 0
    r = comp.rank.at[jnp.maximum(tri_id, 0)].get(mode="promise_in_bounds")
    return jnp.where(hit, jnp.minimum(r, capacity), -1), jnp.any(hit & (r >= capacity))
