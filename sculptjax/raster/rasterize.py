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
from jaxtyping import Array, Float, Int

from sculptjax.errors import InputError
from sculptjax.raster.binning import WINDOWS, RasterPlan, default_plan, raster_plan
from sculptjax.raster.clip import TriangleSetup, map_views, per_view_tables, pixel_grid_ndc, pixel_ndc, triangle_setup
from sculptjax.raster.compact import compaction, pass_setup, pass_slots
from sculptjax.raster.validate import MAX_RESOLUTION, check_raster_inputs, is_concrete
from sculptjax.raster.zbuffer import visibility

__all__ = ["Fragments", "rasterize", "MAX_RESOLUTION"]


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
    where one gather of a 14-value row per pixel was a separate, slower pass. Gathering the
    triangle's setup, not its clip corners, saves re-deriving the edge functions per pixel.
    """
    if derivatives:
        # three passes read the pixel coordinates: from a materialised divmod they are computed
        # once (faster here than 2-D iotas recomputed in each pass)
        i, j = jnp.divmod(jnp.arange(height * width, dtype=jnp.int32), width)
        X, Y = pixel_ndc(i, j, height, width)
    else:  # one pass: iotas fused into it (faster than the divmod)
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


@partial(jax.jit, static_argnames=("height", "width", "plan", "cull_backfaces", "derivatives"))
def _rasterize_jit(pos, faces, height, width, plan, cull_backfaces, derivatives):
    # A single (V, 4) view gains and loses its views axis here, in the compiled program: slicing
    # on the host would dispatch extra operations on every call.
    single = pos.ndim == 2
    pos = pos[None] if single else pos
    # The setup of every view is computed before the loop over views, so that inside it the
    # per-pixel gathers read materialised setup fields: XLA:CPU otherwise fuses the setup into
    # the gather and recomputes it for every gathered value.
    F, cap = faces.shape[0], plan.compact
    setup = lambda fs, p, hom=True: triangle_setup(p, fs, height, width, cull_backfaces, homogeneous=hom)
    full_setup = partial(setup, faces)
    if 0 < cap < F:  # compaction (compact.py): pass 0 of the candidates is set up here
        def tables(fs, p, hom):
            comp = compaction(p, fs, cull_backfaces)
            return (p, comp) + pass_setup(p, fs, comp, 0, cap, height, width, cull_backfaces, hom)
    else:
        tables = lambda fs, p, hom: (p, None, setup(fs, p, hom), None)

    def one(args):
        p, comp, s, ids = args
        more = None
        if comp is not None:
            more = ((comp.count - 1) // cap,
                    lambda q: pass_setup(p, faces, comp, q, cap, height, width, cull_backfaces))
        tid, zw, spilled = visibility(jax.lax.stop_gradient(s), height, width, plan, ids, F, more)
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
    # XLA:CPU's rasterizer slower even for a single view
    frags = map_views(one, per_view_tables(tables, pos, faces))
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
    pos, faces_c, (h, w) = check_raster_inputs(pos_clip, faces, resolution)
    if plan is None:
        if is_concrete(pos_clip) and is_concrete(faces):
            plan = raster_plan(pos, faces_c, (h, w), cull_backfaces=cull_backfaces)
        else:
            plan = default_plan(int(faces_c.shape[0]), h, w)
    elif not isinstance(plan, RasterPlan) or len(plan.capacities) != len(WINDOWS):
        raise InputError(f"plan must be a RasterPlan with {len(WINDOWS)} capacities, got {plan!r}")
    return _rasterize_jit(pos, jnp.asarray(faces_c), h, w, plan, bool(cull_backfaces), bool(derivatives))
