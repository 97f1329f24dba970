"""Texture baking: the field's albedo written into the mesh's UV atlas, seams padded, refined.

1. Rasterize the mesh *in UV space* with ``sculptjax.raster``: each face corner's clip position is
   (2u - 1, 2v - 1, 0, 1), so texel (row i, col j) of an H x W texture is the pixel whose centre is
   uv = ((j + 0.5) / W, 1 - (i + 0.5) / H) (OBJ convention, v up, row 0 on top); the interpolated
   attribute is the corner's world position.
2. Query the field's albedo at those world points (fixed-size jit chunks).
3. Pad the seams ``gutter`` texels deep, so bilinear and mip lookups near a chart border never
   read background: the first ``extrapolate`` rings evaluate the field past the chart edge (the
   nearest triangle's UV -> world map extended), the further rings are dilated (mean of filled
   8-neighbours), and the remaining background gets the mean chart colour (coarse mips).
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
from scipy import ndimage
from jaxtyping import Array, Bool, Float

from sculptjax.core.camera import sample_spherical_cameras
from sculptjax.core.mesh import Mesh
from sculptjax.errors import InputError, NumericalError
from sculptjax.extract.density_grid import evaluate_points
from sculptjax.extract.field import Field

__all__ = ["BakeOptions", "uv_rasterize", "dilate_texture", "bake_texture", "render_textured",
           "render_field_albedo", "refine_texture"]


@dataclasses.dataclass(frozen=True)
class BakeOptions:
    """Bake settings.

    texture_size: texture side in texels (square), 1024 by default.
    gutter: seam padding depth in texels: the first ``extrapolate`` rings take the field's
        albedo at points found by extending the nearest chart triangle's UV -> world map, the
        rest are dilated (mean of filled neighbours); then the background gets the mean colour.
    refine_steps: optax refinement steps (0 = none).
    refine_views: random views per step; refine_resolution: their image side.
    refine_lr: Adam learning rate; camera_distance / fovy: the random views' sphere (degrees).
    chunk_size: points per jit call for albedo queries.
    """

    texture_size: int = 1024
    gutter: int = 8
    extrapolate: int = 2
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
    """Rasterize the atlas -> (world (H, W, 3), coverage (H, W) bool, face id (H, W) int, -1 = none).

    H = W = size. Per-corner arrays (3F corners) are used so a UV vertex shared by corners at
    different positions stays correct. UV triangles of either winding are kept (xatlas mirrors
    some charts).
    """
    from sculptjax.raster import interpolate, rasterize

    uv, pos, faces = _corner_arrays(mesh)
    clip = jnp.concatenate([2.0 * uv - 1.0, jnp.zeros_like(uv[:, :1]), jnp.ones_like(uv[:, :1])], -1)
    frags = rasterize(clip, faces, (size, size), cull_backfaces=False)
    world = interpolate(pos, frags, faces)
    return world, frags.tri_id >= 0, frags.tri_id


def _claim_slivers(mesh: Mesh, tri: np.ndarray) -> np.ndarray:
    """Face ids with the texels under UV slivers added: a face that covers no texel centre
    claims the uncovered texels its edges and centroid pass through (conservative coverage), so
    its colour is baked instead of being borrowed from a neighbouring chart."""
    h, w = tri.shape
    n = int(mesh.faces.shape[0])
    has = np.zeros(n, bool)
    has[tri[tri >= 0]] = True
    miss = np.nonzero(~has)[0]
    out = tri.copy()
    if miss.size == 0:
        return out
    cuv = np.asarray(mesh.uvs, np.float64)[np.asarray(mesh.uv_faces)[miss]] * np.array([w, h])  # texels
    length = np.linalg.norm(cuv - np.roll(cuv, 1, axis=1), axis=-1).max()
    k = int(min(max(2, np.ceil(2 * length) + 1), 256))
    s = np.linspace(0.0, 1.0, k)
    pts = [cuv[:, None, e] * (1 - s[None, :, None]) + cuv[:, None, (e + 1) % 3] * s[None, :, None] for e in range(3)]
    pts.append(cuv.mean(1, keepdims=True))
    pts = np.concatenate(pts, 1)  # (M, 3k + 1, 2) in texel units, v up
    col = np.clip(np.floor(pts[..., 0]).astype(np.int64), 0, w - 1)
    row = np.clip(np.floor(h - pts[..., 1]).astype(np.int64), 0, h - 1)
    face = np.broadcast_to(miss[:, None], col.shape)
    free = tri[row, col] < 0
    out[row[free], col[free]] = face[free]
    return out


def _extrapolate_rings(mesh: Mesh, cov: np.ndarray, tri: np.ndarray, rings: int):
    """World points for the uncovered texels within ``rings`` of a chart, by extending the
    UV -> world affine map of a nearby triangle past its edge.

    The triangle is chosen among those covering the texels of the 5 x 5 neighbourhood as the one
    the texel centre lies least outside of (in barycentric terms), so a texel next to a sliver
    triangle uses that sliver's map. Evaluating the field there makes bilinear lookups that
    straddle a chart border exact to first order (plain dilation is only zeroth-order).
    Returns (texel mask (H, W), world points (M, 3)).
    """
    h, w = cov.shape
    tri = _claim_slivers(mesh, tri)
    dist = ndimage.distance_transform_edt(~cov)
    ring = (~cov) & ((dist <= rings * np.sqrt(2.0) + 1e-6) | (tri >= 0))
    if not ring.any():
        return ring, np.zeros((0, 3), np.float32)
    r, c = np.nonzero(ring)
    offs = np.arange(-2, 3)
    rr = np.clip(r[:, None, None] + offs[None, :, None], 0, h - 1)
    cc = np.clip(c[:, None, None] + offs[None, None, :], 0, w - 1)
    cand = tri[rr, cc].reshape(len(r), -1)  # (M, 25) face ids, -1 = none
    p = np.stack([(c + 0.5) / w, 1.0 - (r + 0.5) / h], -1)[:, None, :]
    cuv = np.asarray(mesh.uvs, np.float64)[np.asarray(mesh.uv_faces)[np.maximum(cand, 0)]]  # (M, 25, 3, 2)
    e1, e2, d = cuv[..., 1, :] - cuv[..., 0, :], cuv[..., 2, :] - cuv[..., 0, :], p - cuv[..., 0, :]
    det = e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0]
    det = np.where(np.abs(det) > 1e-20, det, 1e-20)
    b1 = (d[..., 0] * e2[..., 1] - d[..., 1] * e2[..., 0]) / det
    b2 = (e1[..., 0] * d[..., 1] - e1[..., 1] * d[..., 0]) / det
    bary = np.stack([1.0 - b1 - b2, b1, b2], -1)  # (M, 25, 3)
    outside = np.where(cand >= 0, np.maximum(-bary.min(-1), 0.0), np.inf)
    k = np.argmin(outside, axis=1)
    sel = np.arange(len(r))
    # Far outside every nearby triangle (next to a sliver or a different chart): leave the texel
    # to the dilation rather than throw the query point far off the surface.
    ok = outside[sel, k] <= 1.0
    ring[r[~ok], c[~ok]] = False
    sel, k = sel[ok], k[ok]
    t = cand[sel, k]
    bary = bary[sel, k]
    cpos = np.asarray(mesh.vertices, np.float64)[np.asarray(mesh.faces)[t]]  # (M, 3, 3)
    world = (bary[:, :, None] * cpos).sum(1)
    return ring, world.astype(np.float32)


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
        grown = jnp.where(m[..., None] > 0, t, s / jnp.maximum(n, 1.0)[..., None])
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
    if options.gutter < 0 or options.extrapolate < 0:
        raise InputError(f"gutter and extrapolate must be >= 0, got {options.gutter}, {options.extrapolate}")
    if options.refine_steps > 0 and key is None:
        raise InputError("texture refinement needs a PRNG key (bake_texture(..., key=...))")
    if mesh.uvs is None:
        raise InputError("baking needs UVs: run sculptjax.extract.uv_atlas(mesh) first")
    world, cov, tri = (np.asarray(a) for a in uv_rasterize(mesh, s))
    if not cov.any():
        raise InputError(f"the UV atlas covers no texel of a {s}x{s} texture; check the mesh's UVs")
    ring, ring_world = _extrapolate_rings(mesh, cov, tri, min(int(options.extrapolate), int(options.gutter)))
    if options.gutter == 0:
        ring[:] = False
        ring_world = ring_world[:0]
    pts = np.concatenate([world[cov], ring_world], 0)
    _, alb = evaluate_points(field, pts, chunk_size=options.chunk_size)
    if not np.all(np.isfinite(alb)):
        bad = pts[~np.all(np.isfinite(alb), -1)]
        raise NumericalError(f"the field returned NaN albedo at {len(bad)} surface points, within "
                             f"{np.round(bad.min(0), 4).tolist()} .. {np.round(bad.max(0), 4).tolist()}")
    tex = np.zeros((s, s, 3), np.float32)
    n = int(cov.sum())
    tex[cov] = np.clip(alb[:n], 0.0, 1.0)
    tex[ring] = np.clip(alb[n:], 0.0, 1.0)
    filled = cov | ring
    tex, _ = dilate_texture(jnp.asarray(tex), jnp.asarray(filled), max(0, int(options.gutter) - int(options.extrapolate)))
    out = mesh.replace(texture=tex)
    if options.refine_steps > 0:
        out, _ = refine_texture(out, field, key, options)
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
                   target_fn: Optional[Callable] = None) -> Tuple[Mesh, Float[Array, "S"]]:
    """Refine ``mesh.texture`` by differentiable rendering against the field (optax Adam, lax.scan).

    Each step draws ``refine_views`` random cameras (explicit key), renders the textured mesh and
    the target (``target_fn(cameras) -> (rgb, mask)``, default: the field's albedo on the visible
    surface, ``render_field_albedo``) and takes an Adam step on the masked MSE.
    Returns (mesh with the refined texture, (refine_steps,) loss before each step).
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
        with jax.numpy_dtype_promotion("standard"):  # optax mixes int counts and float decays
            upd, st = opt.update(g, st, tex)
        tex = jnp.clip(optax.apply_updates(tex, upd), 0.0, 1.0)
        return (tex, st), loss

    @jax.jit
    def run(tex, keys):
        with jax.numpy_dtype_promotion("standard"):
            st0 = opt.init(tex)
        (tex, _), losses = jax.lax.scan(step, (tex, st0), keys)
        return tex, losses

    if int(options.refine_steps) < 1:
        raise InputError(f"refine_steps must be >= 1, got {options.refine_steps}")
    tex, losses = run(tex0, jax.random.split(key, int(options.refine_steps)))
    return mesh.replace(texture=tex), losses
