"""Texture baking: the field's albedo written into the mesh's UV atlas, seams padded, refined.

1. Rasterize the mesh *in UV space* with ``sculptjax.raster``: each face corner's clip position is
   (2u - 1, 2v - 1, 0, 1), so texel (row i, col j) of an H x W texture is the pixel whose centre is
   uv = ((j + 0.5) / W, 1 - (i + 0.5) / H) (OBJ convention, v up, row 0 on top); the interpolated
   attribute is the corner's world position.
2. Query the field's albedo at those world points (fixed-size jit chunks).
3. Pad the seams: dilate every chart into the gutter ``gutter`` texels deep, each new texel the
   mean of its already-filled 8-neighbours, so bilinear and mip lookups near a chart border
   never read background; the remaining background gets the mean chart colour (coarse mips).
4. Optionally refine by differentiable rendering (optax Adam): render the textured mesh from
   random views and match the field's own albedo on the visible surface (or any ``target_fn``).

Notation: F faces, T = H x W texels, B views per refinement step.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Bool, Float

from sculptjax.core.camera import sample_spherical_cameras
from sculptjax.core.mesh import Mesh
from sculptjax.errors import InputError
from sculptjax.extract.density_grid import evaluate_points
from sculptjax.extract.field import Field

__all__ = ["BakeOptions", "uv_rasterize", "dilate_texture", "bake_texture", "render_textured",
           "render_field_albedo", "refine_texture"]


@dataclasses.dataclass(frozen=True)
class BakeOptions:
    """Bake settings.

    texture_size: texture side in texels (square), 1024 by default.
    gutter: dilation depth in texels (seam padding).
    refine_steps: optax refinement steps (0 = none).
    refine_views: random views per step; refine_resolution: their image side.
    refine_lr: Adam learning rate; camera_distance / fovy: the random views' sphere (degrees).
    chunk_size: points per jit call for albedo queries.
    """

    texture_size: int = 1024
    gutter: int = 8
    refine_steps: int = 0
    refine_views: int = 2
    refine_resolution: int = 256
    refine_lr: float = 0.01
    camera_distance: float = 3.8
    fovy: float = 20.0
    chunk_size: int = 1 << 17


def _corner_arrays(mesh: Mesh):
    if mesh.uvs is None:
        raise InputError("baking needs UVs: run sculptjax.extract.uv_atlas(mesh) first")
    f = mesh.faces
    n = f.shape[0]
    uv = mesh.uvs[mesh.uv_faces].reshape(-1, 2)
    pos = mesh.vertices[f].reshape(-1, 3)
    faces = jnp.arange(3 * n, dtype=jnp.int32).reshape(n, 3)
    return uv, pos, faces


def uv_rasterize(mesh: Mesh, size: int):
    """Rasterize the atlas -> (world positions (H, W, 3), coverage (H, W) bool), H = W = size.

    Per-corner arrays (3F corners) are used so a UV vertex shared by corners at different
    positions stays correct.
    """
    from sculptjax.raster import interpolate, rasterize

    uv, pos, faces = _corner_arrays(mesh)
    clip = jnp.concatenate([2.0 * uv - 1.0, jnp.zeros_like(uv[:, :1]), jnp.ones_like(uv[:, :1])], -1)
    frags = rasterize(clip[None], faces, (size, size))
    world = interpolate(pos[None], frags, faces)
    world = world[0] if world.ndim == 4 else world
    tri = frags.tri_id[0] if frags.tri_id.ndim == 3 else frags.tri_id
    return world, tri >= 0


@functools.partial(jax.jit, static_argnames=("iterations",))
def dilate_texture(texture: Float[Array, "H W C"], mask: Bool[Array, "H W"], iterations: int = 8):
    """Grow the covered texels ``iterations`` rings outward; fill the rest with the mean colour.

    Each new texel is the mean of its covered 8-neighbours (a ``lax.fori_loop``), so colours
    extend across chart borders without bleeding background. Returns (texture, grown mask
    before the final fill).
    """
    m0 = mask.astype(texture.dtype)

    def shifts(a):
        p = jnp.pad(a, ((1, 1), (1, 1)) + ((0, 0),) * (a.ndim - 2))
        h, w = a.shape[:2]
        return sum(p[1 + di:1 + di + h, 1 + dj:1 + dj + w] for di in (-1, 0, 1) for dj in (-1, 0, 1))

    def body(_, carry):
        t, m = carry
        s = shifts(t * m[..., None])
        n = shifts(m)
        grown = jnp.where(m > 0, t, s / jnp.maximum(n, 1.0)[..., None])
        return grown, jnp.maximum(m, (n > 0).astype(m.dtype))

    tex, m = jax.lax.fori_loop(0, iterations, body, (texture * m0[..., None], m0))
    mean = (texture * m0[..., None]).sum((0, 1)) / jnp.maximum(m0.sum(), 1.0)
    out = jnp.where(m[..., None] > 0, tex, mean)
    return out, m > 0


def bake_texture(mesh: Mesh, field: Field, options: BakeOptions = BakeOptions(), *, key=None) -> Mesh:
    """Bake ``field``'s albedo into ``mesh``'s atlas -> the mesh with an (S, S, 3) texture.

    Args:
        mesh: mesh with per-corner UVs (``uv_atlas``).
        field: the Field whose albedo is baked (density is not used).
        options: BakeOptions (size, gutter, optional refinement).
        key: PRNG key for the refinement's random views (required when refine_steps > 0).
    """
    s = int(options.texture_size)
    if s < 2:
        raise InputError(f"texture_size must be at least 2, got {options.texture_size}")
    if options.gutter < 0:
        raise InputError(f"gutter must be >= 0, got {options.gutter}")
    world, cov = uv_rasterize(mesh, s)
    world = np.asarray(world)
    cov = np.asarray(cov)
    if not cov.any():
        raise InputError(f"the UV atlas covers no texel of a {s}x{s} texture; check the mesh's UVs")
    tex = np.zeros((s, s, 3), np.float32)
    _, alb = evaluate_points(field, world[cov], chunk_size=options.chunk_size)
    if not np.all(np.isfinite(alb)):
        bad = world[cov][~np.all(np.isfinite(alb), -1)]
        raise InputError(f"the field returned NaN albedo at {len(bad)} surface points, within "
                         f"{np.round(bad.min(0), 4).tolist()} .. {np.round(bad.max(0), 4).tolist()}")
    tex[cov] = np.clip(alb, 0.0, 1.0)
    tex, _ = dilate_texture(jnp.asarray(tex), jnp.asarray(cov), int(options.gutter))
    out = mesh.replace(texture=tex)
    if options.refine_steps > 0:
        if key is None:
            raise InputError("texture refinement needs a PRNG key (bake_texture(..., key=...))")
        out = refine_texture(out, field, key, options)
    return out


def render_textured(mesh: Mesh, cameras, texture=None):
    """Render the textured mesh's albedo from a batch of cameras -> (rgb (B, H, W, 3), mask (B, H, W)).

    ``cameras`` is a batched Camera (leading axis B on its traced fields). Differentiable in
    ``texture`` (defaults to ``mesh.texture``).
    """
    from sculptjax.raster import interpolate, rasterize, texture as sample

    tex = mesh.texture if texture is None else texture
    uv, pos, faces = _corner_arrays(mesh)
    clip = jax.vmap(lambda c: c.to_clip(pos))(cameras)
    frags = rasterize(clip, faces, (cameras.height, cameras.width))
    uvs = interpolate(jnp.broadcast_to(uv, (clip.shape[0],) + uv.shape), frags, faces)
    mask = frags.tri_id >= 0
    rgb = jax.vmap(lambda u: sample(tex, u))(uvs)
    return jnp.where(mask[..., None], rgb[..., :3], 0.0), mask


def render_field_albedo(mesh: Mesh, field: Field, cameras):
    """The field's albedo at the mesh surface seen from each camera -> (rgb (B, H, W, 3), mask)."""
    from sculptjax.raster import interpolate, rasterize

    _, pos, faces = _corner_arrays(mesh)
    clip = jax.vmap(lambda c: c.to_clip(pos))(cameras)
    frags = rasterize(clip, faces, (cameras.height, cameras.width))
    world = interpolate(jnp.broadcast_to(pos, (clip.shape[0],) + pos.shape), frags, faces)
    mask = frags.tri_id >= 0
    _, alb = field.fn(field.params, world.reshape(-1, 3))
    rgb = jnp.clip(alb.reshape(world.shape), 0.0, 1.0)
    return jnp.where(mask[..., None], rgb, 0.0), mask


def refine_texture(mesh: Mesh, field: Field, key, options: BakeOptions = BakeOptions(), *,
                   target_fn: Optional[Callable] = None) -> Mesh:
    """Refine ``mesh.texture`` by differentiable rendering against the field (optax Adam, lax.scan).

    Each step draws ``refine_views`` random cameras (explicit key), renders the textured mesh and
    the target (``target_fn(cameras) -> (rgb, mask)``, default: the field's albedo on the visible
    surface, ``render_field_albedo``) and takes an Adam step on the masked MSE.
    """
    if mesh.texture is None:
        raise InputError("refine_texture needs an initial texture (bake_texture first)")
    tfn = target_fn or (lambda cams: render_field_albedo(mesh, field, cams))
    opt = optax.adam(options.refine_lr)
    tex0 = mesh.texture[..., :3]

    def loss_fn(tex, cams):
        target, tmask = tfn(cams)
        rgb, mask = render_textured(mesh, cams, tex)
        m = (mask & tmask)[..., None].astype(rgb.dtype)
        return jnp.sum(m * (rgb - jax.lax.stop_gradient(target)) ** 2) / jnp.maximum(jnp.sum(m) * 3.0, 1.0)

    def step(carry, k):
        tex, st = carry
        cams, _ = sample_spherical_cameras(k, options.refine_views, distance_range=(options.camera_distance,) * 2,
                                           fovy_range=(options.fovy,) * 2, width=options.refine_resolution)
        loss, g = jax.value_and_grad(loss_fn)(tex, cams)
        upd, st = opt.update(g, st, tex)
        tex = jnp.clip(optax.apply_updates(tex, upd), 0.0, 1.0)
        return (tex, st), loss

    @jax.jit
    def run(tex, keys):
        (tex, _), losses = jax.lax.scan(step, (tex, opt.init(tex)), keys)
        return tex, losses

    tex, _ = run(tex0, jax.random.split(key, int(options.refine_steps)))
    return mesh.replace(texture=tex)
