"""Sample placement along rays: bound intersection, stratified, importance, occupancy grid.

Notation: R rays with origins o and unit directions d; a sample at distance t is o + t·d.
Samples are returned as *interval edges* ``t`` (R, S+1): sample k covers [t_k, t_{k+1}] and is
evaluated at its midpoint (NeRF, Mildenhall et al. 2020, eq. 3; mip-NeRF 360's step functions).

- ``ray_aabb``: entry/exit distances of the cube [-r, r]^3 (slab method).
- ``stratified_edges``: one jittered sample per equal sub-interval of [near, far] (NeRF §4).
- ``importance_edges``: inverse-CDF resampling of a piecewise-constant pdf given by weights
  (NeRF §5.2 hierarchical sampling).
- Occupancy grid (Instant-NGP §4 / nerfacc): a (G, G, G) bool grid of the bound, refreshed from
  the field with an EMA of densities; ``occupied_edges`` puts all S samples inside occupied cells
  (fixed shapes: empty space is skipped by *where* samples go, not by dropping them).
"""

from __future__ import annotations

from typing import NamedTuple, Tuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

__all__ = ["ray_aabb", "stratified_edges", "importance_edges", "OccupancyGrid",
           "occupancy_grid_init", "occupancy_grid_update", "occupancy_lookup", "occupied_edges"]


def ray_aabb(origins: Float[Array, "R 3"], dirs: Float[Array, "R 3"], radius
             ) -> Tuple[Float[Array, "R"], Float[Array, "R"], Bool[Array, "R"]]:
    """Entry ``near`` and exit ``far`` distance of each ray with [-radius, radius]^3, and a hit mask.

    Rays that miss get near = far = 0 and hit = False. Rays starting inside start at 0.
    """
    r = jnp.asarray(radius, jnp.float32)
    safe = jnp.where(jnp.abs(dirs) < 1e-9, jnp.where(dirs >= 0, 1e-9, -1e-9), dirs)
    inv = 1.0 / safe
    t0 = (-r - origins) * inv
    t1 = (r - origins) * inv
    near = jnp.max(jnp.minimum(t0, t1), axis=-1)
    far = jnp.min(jnp.maximum(t0, t1), axis=-1)
    near = jnp.maximum(near, 0.0)
    hit = far > near
    return jnp.where(hit, near, 0.0), jnp.where(hit, far, 0.0), hit


def stratified_edges(key, near: Float[Array, "R"], far: Float[Array, "R"], n: int,
                     randomized: bool = True) -> Float[Array, "R n+1"]:
    """Edges of n equal intervals of [near, far], the inner edges jittered when ``randomized``.

    With jitter every inner edge moves by up to half a bin (kept sorted and inside the bound), so
    the sample midpoints cover the whole interval over training instead of a fixed lattice.
    """
    u = jnp.linspace(0.0, 1.0, n + 1, dtype=jnp.float32)
    t = near[:, None] + (far - near)[:, None] * u[None]
    if randomized:
        # shift every edge by the same random fraction of a bin per ray, clamped to the bound
        step = ((far - near) / n)[:, None]
        jitter = jax.random.uniform(key, (near.shape[0], n + 1), jnp.float32, -0.5, 0.5) * step
        t = jnp.clip(t + jitter.at[:, 0].set(0.0).at[:, -1].set(0.0), near[:, None], far[:, None])
        t = jnp.sort(t, axis=-1)
    return t


def importance_edges(key, edges: Float[Array, "R S+1"], weights: Float[Array, "R S"], n: int,
                     randomized: bool = True, pad: float = 0.01) -> Float[Array, "R n+1"]:
    """Resample n+1 edges from the piecewise-constant pdf proportional to ``weights`` + pad.

    Gradients are stopped through the new positions (as in NeRF / threestudio).
    """
    edges = jax.lax.stop_gradient(edges)
    w = jax.lax.stop_gradient(weights) + pad
    pdf = w / jnp.maximum(jnp.sum(w, axis=-1, keepdims=True), 1e-12)
    cdf = jnp.concatenate([jnp.zeros_like(pdf[:, :1]), jnp.cumsum(pdf, axis=-1)], axis=-1)
    cdf = cdf.at[:, -1].set(1.0)
    if randomized:
        u = (jnp.arange(n + 1, dtype=jnp.float32)[None] + jax.random.uniform(key, (edges.shape[0], n + 1))) / (n + 1)
        u = jnp.sort(u, axis=-1)
    else:
        u = jnp.broadcast_to(jnp.linspace(0.0, 1.0, n + 1, dtype=jnp.float32), (edges.shape[0], n + 1))

    def invert(c, e, uu):
        i = jnp.clip(jnp.searchsorted(c, uu, side="right") - 1, 0, c.shape[0] - 2)
        c0, c1 = c[i], c[i + 1]
        frac = jnp.where(c1 > c0, (uu - c0) / jnp.maximum(c1 - c0, 1e-12), 0.0)
        return e[i] + frac * (e[i + 1] - e[i])

    return jax.vmap(invert)(cdf, edges, u)


class OccupancyGrid(NamedTuple):
    """Occupancy of the bound: ``density`` (G, G, G) EMA of max density per cell, ``occupied`` bool."""

    density: Float[Array, "G G G"]
    occupied: Bool[Array, "G G G"]


def occupancy_grid_init(resolution: int = 64) -> OccupancyGrid:
    """A grid that starts fully occupied (nothing is skipped until the first update)."""
    g = int(resolution)
    return OccupancyGrid(jnp.full((g, g, g), 1e3, jnp.float32), jnp.ones((g, g, g), bool))


def _cell_centres(g: int, radius) -> Float[Array, "G3 3"]:
    c = (jnp.arange(g, dtype=jnp.float32) + 0.5) / g * 2.0 - 1.0
    xyz = jnp.stack(jnp.meshgrid(c, c, c, indexing="ij"), -1).reshape(-1, 3)
    return xyz * jnp.asarray(radius, jnp.float32)


def occupancy_grid_update(grid: OccupancyGrid, key, density_fn, radius, *, decay: float = 0.95,
                          threshold: float = 0.01, chunk: int = 65536) -> OccupancyGrid:
    """One Instant-NGP refresh: density at a jittered point of every cell, EMA, threshold.

    ``density_fn(points (M, 3)) -> (M,)``; threshold is on sigma·cell_size (an opacity-like value).
    """
    g = grid.density.shape[0]
    r = jnp.asarray(radius, jnp.float32)
    cell = 2.0 * r / g
    pts = _cell_centres(g, r) + jax.random.uniform(key, (g ** 3, 3), jnp.float32, -0.5, 0.5) * cell
    n = pts.shape[0]
    pad = (-n) % chunk
    pts_p = jnp.concatenate([pts, jnp.zeros((pad, 3), jnp.float32)]).reshape(-1, min(chunk, n + pad), 3)
    sig = jax.lax.map(density_fn, pts_p).reshape(-1)[:n].reshape(g, g, g)
    dens = jnp.maximum(grid.density * decay, jax.lax.stop_gradient(sig))
    return OccupancyGrid(dens, dens * cell > threshold)


def occupancy_lookup(grid: OccupancyGrid, points: Float[Array, "N 3"], radius) -> Bool[Array, "N"]:
    """Whether each point lies in an occupied cell (points outside the bound: False)."""
    g = grid.occupied.shape[0]
    r = jnp.asarray(radius, jnp.float32)
    ijk = jnp.floor((points + r) / (2.0 * r) * g).astype(jnp.int32)
    inside = jnp.all((ijk >= 0) & (ijk < g), axis=-1)
    ijk = jnp.clip(ijk, 0, g - 1)
    return inside & grid.occupied[ijk[:, 0], ijk[:, 1], ijk[:, 2]]


def occupied_edges(key, grid: OccupancyGrid, origins, dirs, near, far, n: int, radius,
                   probe: int = 4, randomized: bool = True) -> Float[Array, "R n+1"]:
    """n samples per ray placed only in occupied cells (uniform there), by inverse CDF over a fine
    probe of ``probe·n`` grid lookups (no field evaluations). Rays crossing no occupied cell fall
    back to stratified samples."""
    m = probe * n
    k1, k2 = jax.random.split(key)
    probe_edges = stratified_edges(k1, near, far, m, randomized=False)
    mid = 0.5 * (probe_edges[:, 1:] + probe_edges[:, :-1])
    pts = origins[:, None, :] + mid[..., None] * dirs[:, None, :]
    occ = occupancy_lookup(grid, pts.reshape(-1, 3), radius).reshape(mid.shape).astype(jnp.float32)
    any_occ = jnp.any(occ > 0, axis=-1, keepdims=True)
    w = jnp.where(any_occ, occ, 1.0)
    return importance_edges(k2, probe_edges, w, n, randomized=randomized, pad=0.0)
