"""Volume rendering of the field: emission-absorption alpha compositing (NeRF, Mildenhall et al.
2020, eq. 3) with a solid background colour.

Notation (per ray, samples k = 0..S-1 on intervals [t_k, t_{k+1}]):
    delta_k = t_{k+1} - t_k,  alpha_k = 1 - exp(-sigma_k delta_k)
    T_k     = exp(-sum_{j<k} sigma_j delta_j)             transmittance
    w_k     = T_k alpha_k                                   compositing weight
    C       = sum_k w_k c_k + (1 - sum_k w_k) · background  colour
    opacity = sum_k w_k,  depth = sum_k w_k t_mid_k (distance along the ray, no background term)
    normal  = sum_k w_k n_k  (world space, not renormalised; threestudio's comp_normal)
"""

from __future__ import annotations

import dataclasses
from typing import Dict, List, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.core.camera import Camera
from sculptjax.errors import ConfigError
from sculptjax.nerf.field import FieldConfig, field_apply, field_with_normals
from sculptjax.nerf.sampling import (OccupancyGrid, importance_edges, occupied_edges, ray_aabb,
                                     stratified_edges)
from sculptjax.sharding import constrain_batch

__all__ = ["RenderConfig", "composite", "render_rays", "render_rays_chunked", "render_ray_sets", "render_image",
           "camera_rays"]


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """Sampling and output options (static: they fix shapes)."""

    num_samples: int = 512          # stratified (or occupancy-guided) samples per ray
    num_importance: int = 0         # extra importance-resampled samples (0: off)
    randomized: bool = True         # jitter samples (training); False for evaluation
    normals: bool = False           # compute analytic normals (needed by normal losses)
    normal_perturb: float = 0.01    # std of the 3D normal-smoothness perturbation (threestudio)
    chunk: int = 4096               # rays per chunk in render_image and render_rays_chunked

    def __post_init__(self):
        if self.num_samples < 1 or self.num_importance < 0 or self.chunk < 1:
            raise ConfigError("render: num_samples and chunk must be >= 1, num_importance >= 0")


def composite(sigma: Float[Array, "R S"], rgb: Float[Array, "R S 3"], edges: Float[Array, "R S+1"],
              background: Float[Array, "3"]) -> Dict[str, Array]:
    """Alpha compositing; returns rgb (R, 3), opacity (R,), depth (R,), weights (R, S)."""
    delta = edges[:, 1:] - edges[:, :-1]
    tau = sigma * delta
    trans = jnp.exp(-jnp.concatenate([jnp.zeros_like(tau[:, :1]), jnp.cumsum(tau[:, :-1], axis=-1)], -1))
    w = trans * (1.0 - jnp.exp(-tau))
    opacity = jnp.sum(w, axis=-1)
    mid = 0.5 * (edges[:, 1:] + edges[:, :-1])
    out_rgb = jnp.sum(w[..., None] * rgb, axis=1) + (1.0 - opacity)[:, None] * background
    return {"rgb": out_rgb, "opacity": opacity, "depth": jnp.sum(w * mid, axis=-1), "weights": w}


def _eval(params, fcfg: FieldConfig, pts: Float[Array, "R S 3"]):
    """Density (R, S) and albedo (R, S, 3) at the samples."""
    s, a = field_apply(params, pts.reshape(-1, 3), fcfg)
    return s.reshape(pts.shape[:2]), a.reshape(pts.shape)


def render_rays(params, fcfg: FieldConfig, rcfg: RenderConfig, origins: Float[Array, "R 3"],
                dirs: Float[Array, "R 3"], key, background: Float[Array, "3"],
                grid: Optional[OccupancyGrid] = None) -> Dict[str, Array]:
    """Render R rays through the field.

    Returns rgb (R, 3), opacity (R,), depth (R,) ray distance, weights (R, S'), and with
    ``rcfg.normals``: normal (R, 3) composited, sample_normals (R, S', 3), normal_perturb_delta
    (R, S') |n(x) - n(x + eps)| summed over xyz (the 3D smoothness term per sample).
    S' = num_samples + num_importance. Samples are inside the bound only; rays missing it show
    the background.
    """
    k1, k2, k3 = jax.random.split(key, 3)
    near, far, hit = ray_aabb(origins, dirs, fcfg.radius)
    n = rcfg.num_samples
    if grid is None:
        edges = stratified_edges(k1, near, far, n, rcfg.randomized)
    else:
        edges = occupied_edges(k1, grid, origins, dirs, near, far, n, fcfg.radius,
                               randomized=rcfg.randomized)
    if rcfg.num_importance > 0:
        mid = 0.5 * (edges[:, 1:] + edges[:, :-1])
        pts = origins[:, None] + mid[..., None] * dirs[:, None]
        s, _ = _eval(jax.lax.stop_gradient(params), fcfg, pts)
        w0 = composite(s, jnp.zeros(s.shape + (3,), jnp.float32), edges, background)["weights"]
        fine = importance_edges(k2, edges, w0, rcfg.num_importance, rcfg.randomized)
        # merge: the union of both edge sets (n+1 coarse + m fine), sorted: n+m intervals
        edges = jnp.sort(jnp.concatenate([edges, fine[:, 1:]], axis=-1), axis=-1)
    mid = 0.5 * (edges[:, 1:] + edges[:, :-1])
    pts = origins[:, None] + mid[..., None] * dirs[:, None]
    if rcfg.normals:
        # the samples and their perturbed copies (3D smoothness) in one pass through the field
        eps = jax.random.normal(k3, pts.shape, jnp.float32) * jnp.float32(rcfg.normal_perturb)
        flat = pts.reshape(-1, 3)
        s, albedo, n = field_with_normals(params, jnp.concatenate([flat, flat + eps.reshape(-1, 3)]), fcfg,
                                          n_albedo=flat.shape[0])
        sigma, albedo = s[:flat.shape[0]].reshape(pts.shape[:2]), albedo.reshape(pts.shape)
        normals, n2 = n[:flat.shape[0]].reshape(pts.shape), n[flat.shape[0]:].reshape(pts.shape)
    else:
        sigma, albedo = _eval(params, fcfg, pts)
    sigma = jnp.where(hit[:, None], sigma, 0.0)
    out = composite(sigma, albedo, edges, background)
    if rcfg.normals:
        out["normal"] = jnp.sum(out["weights"][..., None] * normals, axis=1)
        out["sample_normals"] = normals
        out["normal_perturb_delta"] = jnp.sum(jnp.abs(normals - n2), axis=-1)
    return out


def render_rays_chunked(params, fcfg: FieldConfig, rcfg: RenderConfig, origins: Float[Array, "R 3"],
                        dirs: Float[Array, "R 3"], key, background: Float[Array, "3"],
                        grid: Optional[OccupancyGrid] = None,
                        outputs: Optional[Sequence[str]] = None, mesh=None) -> Dict[str, Array]:
    """``render_rays`` over ``rcfg.chunk`` rays at a time, each chunk under ``jax.checkpoint``.

    Same outputs as ``render_rays`` (R leading), or only the keys in ``outputs`` (the per-sample
    ones are large). Differentiating it keeps only each chunk's inputs
    and recomputes that chunk's forward in the backward pass, so the memory of a training step is
    one chunk's graph (second order through the hash grid included) plus the per-ray outputs,
    whatever the number of rays: the official run renders 128²-512² reference views with 512
    samples per ray, which unchunked needs ~265 GB for a 128² step. Chunk c draws its jitter from
    ``fold_in(key, c)``. With a device ``mesh`` (``sculptjax.sharding``) each chunk's rays are split
    across its devices and the field parameters replicated; the draws do not depend on the split.
    """
    return render_ray_sets(params, fcfg, rcfg, [(origins, dirs, key)], background, grid, outputs, mesh)[0]


def render_ray_sets(params, fcfg: FieldConfig, rcfg: RenderConfig,
                    rays: Sequence[Tuple[Float[Array, "R 3"], Float[Array, "R 3"], Array]],
                    background: Float[Array, "3"], grid: Optional[OccupancyGrid] = None,
                    outputs: Optional[Sequence[str]] = None, mesh=None) -> List[Dict[str, Array]]:
    """``render_rays_chunked`` of several ray sets, each (origins, dirs, key), in one ``lax.map``.

    One output dict per set. The chunks of all sets go through the same rematerialised body, so a
    program rendering several views (a training step's reference and random views) holds, and
    differentiates, the render once. The chunk size is ``rcfg.chunk`` or the largest set if that
    is smaller; a smaller set is padded to it, and its rays draw what they draw rendered alone
    (chunk c of a set from ``fold_in(key, c)``; a random draw of more rows begins with the draw of
    fewer under JAX's default partitionable threefry).
    """
    c = min(rcfg.chunk, max(o.shape[0] for o, _, _ in rays))
    o_p, d_p, keys = [], [], []
    for origins, dirs, key in rays:
        pad = (-origins.shape[0]) % c
        o_p.append(jnp.concatenate([origins, jnp.broadcast_to(origins[:1], (pad, 3))]).reshape(-1, c, 3))
        d_p.append(jnp.concatenate([dirs, jnp.broadcast_to(dirs[:1], (pad, 3))]).reshape(-1, c, 3))
        keys.append(jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(o_p[-1].shape[0])))

    @jax.checkpoint
    def one(p, oo, dd, kk):
        oo, dd = constrain_batch((oo, dd), mesh)
        r = render_rays(p, fcfg, rcfg, oo, dd, kk, background, grid)
        return r if outputs is None else {k: r[k] for k in outputs}

    res = jax.lax.map(lambda a: one(params, *a), tuple(jnp.concatenate(x) for x in (o_p, d_p, keys)))
    out, first = [], 0
    for (origins, _, _), chunks in zip(rays, o_p):
        n_chunks = chunks.shape[0]
        out.append({k: v[first:first + n_chunks].reshape((-1,) + v.shape[2:])[:origins.shape[0]]
                    for k, v in res.items()})
        first += n_chunks
    return out


def camera_rays(camera: Camera):
    """World origins (H·W, 3) and unit directions (H·W, 3) through each pixel centre, row-major."""
    # same pixel frame as Camera.ray_directions (centres at j + 0.5, i + 0.5; row 0 at the top)
    j, i = jnp.meshgrid(jnp.arange(camera.width, dtype=jnp.float32) + 0.5,
                        jnp.arange(camera.height, dtype=jnp.float32) + 0.5)
    d = jnp.stack([(j - camera.cx) / camera.fx, -(i - camera.cy) / camera.fy, -jnp.ones_like(j)], -1)
    c2w = camera.camera_to_world
    d = d.reshape(-1, 3) @ c2w[:3, :3].T
    d = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    o = jnp.broadcast_to(c2w[:3, 3], d.shape)       # the camera's position
    return o, d


def render_image(params, fcfg: FieldConfig, rcfg: RenderConfig, camera: Camera, key,
                 background: Float[Array, "3"], grid: Optional[OccupancyGrid] = None) -> Dict[str, Array]:
    """Render a whole camera view in chunks of rays.

    Returns rgb (H, W, 3), opacity (H, W), depth (H, W) camera-space z composited like colour
    (sum_k w_k z_k: 0 where nothing is hit), and normal (H, W, 3) when ``rcfg.normals``.
    """
    h, w = camera.height, camera.width
    o, d = camera_rays(camera)
    keep = ("rgb", "opacity", "depth") + (("normal",) if rcfg.normals else ())
    res = render_rays_chunked(params, fcfg, rcfg, o, d, key, background, grid, outputs=keep)
    forward = -camera.world_to_camera[2, :3]          # viewing axis in world coordinates
    z = res["depth"] * (d @ forward)
    out = {"rgb": res["rgb"].reshape(h, w, 3), "opacity": res["opacity"].reshape(h, w),
           "depth": z.reshape(h, w)}
    if rcfg.normals:
        out["normal"] = res["normal"].reshape(h, w, 3)
    return out
