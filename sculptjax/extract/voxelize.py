"""The voxel route: a watertight (or nearly) mesh -> a density/albedo Field on a grid.

The signed distance is sampled on a grid with libigl (fast generalised winding number for the
sign, so small holes do not flip it), the albedo at each grid point is the mesh's colour at the
closest surface point (texture through the per-corner UVs, else vertex colours, else grey), and
the field is their trilinear interpolation with ``density = sdf_to_density(sdf, alpha, beta)``
(VolSDF, see ``field.py``). The demo asset and user meshes then take the same isosurface/atlas/
bake path as a NeRF, and the round trip can be measured against the original.

Narrow band: exact distances are needed only near the surface. The distance is computed on a
grid ``coarse_factor`` times coarser, then level by level at twice the resolution: trilinearly
upsampled (the SDF is 1-Lipschitz, so the upsampled value is within one coarser cell diagonal of
the truth) and recomputed exactly where the upsampled value is within that diagonal plus 2 beta
of zero. Far points keep the upsampled value, whose sign is then certain and whose density is
saturated anyway.

Notation: R grid points per axis (vertex-centred over bbox), s signed distance (negative inside).
"""

from __future__ import annotations

import numpy as np
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float
from scipy import ndimage

from sculptjax.core.mesh import Mesh
from sculptjax.errors import InputError
from sculptjax.extract.density_grid import grid_resolution, grid_spacing
from sculptjax.extract.field import Field, make_bbox, sdf_to_density

__all__ = ["is_closed_manifold", "mesh_sdf_grid", "voxelize", "voxel_field_fn", "mesh_colors_at", "trilinear"]


def trilinear(grid: Float[Array, "X Y Z ..."], bbox: Float[Array, "2 3"],
              points: Float[Array, "N 3"]) -> Float[Array, "N ..."]:
    """Trilinear interpolation of a vertex-centred grid over ``bbox`` at world points (clamped)."""
    shape = jnp.asarray(grid.shape[:3], jnp.float32)
    u = (points - bbox[0]) / (bbox[1] - bbox[0]) * (shape - 1.0)
    u = jnp.clip(u, 0.0, shape - 1.0)
    i0 = jnp.minimum(jnp.floor(u), shape - 2.0)
    t = u - i0
    i0 = i0.astype(jnp.int32)
    out = 0.0
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                w = ((t[:, 0] if dx else 1.0 - t[:, 0]) * (t[:, 1] if dy else 1.0 - t[:, 1])
                     * (t[:, 2] if dz else 1.0 - t[:, 2]))
                v = grid[i0[:, 0] + dx, i0[:, 1] + dy, i0[:, 2] + dz]
                out = out + (w.reshape(w.shape + (1,) * (v.ndim - 1)) * v)
    return out


def voxel_field_fn(params, points: Float[Array, "N 3"]):
    """Field function of a voxelized mesh: ``params = {sdf, albedo, bbox, alpha, beta}``.

    sdf: (R, R, R), albedo: (R, R, R, 3), bbox: (2, 3). Returns (density (N,), albedo (N, 3)).
    """
    s = trilinear(params["sdf"], params["bbox"], points)
    a = trilinear(params["albedo"], params["bbox"], points)
    return sdf_to_density(s, params["alpha"], params["beta"]), jnp.clip(a, 0.0, 1.0)


def _sample_texture(tex: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup, OBJ convention (v = 0 bottom row), wrap = repeat."""
    h, w = tex.shape[:2]
    x = np.mod(uv[:, 0], 1.0) * w - 0.5
    y = (1.0 - np.mod(uv[:, 1], 1.0)) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    tx, ty = (x - x0)[:, None], (y - y0)[:, None]
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)
    px = lambda a: np.mod(a, w)
    py = lambda a: np.mod(a, h)
    c00 = tex[py(y0), px(x0)]
    c01 = tex[py(y0), px(x0 + 1)]
    c10 = tex[py(y0 + 1), px(x0)]
    c11 = tex[py(y0 + 1), px(x0 + 1)]
    return (c00 * (1 - tx) * (1 - ty) + c01 * tx * (1 - ty) + c10 * (1 - tx) * ty + c11 * tx * ty)


def mesh_colors_at(mesh: Mesh, face_index: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The mesh's RGB colour at surface points lying on the given faces -> (N, 3) float32.

    Texture (through the per-corner UVs) if present, else vertex colours, else 0.8 grey.
    """
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64)[face_index]
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    # barycentrics of the (closest) points in their triangles
    v0, v1, v2 = b - a, c - a, points - a
    d00 = (v0 * v0).sum(1); d01 = (v0 * v1).sum(1); d11 = (v1 * v1).sum(1)
    d20 = (v2 * v0).sum(1); d21 = (v2 * v1).sum(1)
    den = np.where(np.abs(d00 * d11 - d01 * d01) > 1e-30, d00 * d11 - d01 * d01, 1.0)
    wb = (d11 * d20 - d01 * d21) / den
    wc = (d00 * d21 - d01 * d20) / den
    bary = np.clip(np.stack([1 - wb - wc, wb, wc], 1), 0.0, 1.0)
    bary /= np.maximum(bary.sum(1, keepdims=True), 1e-12)
    if mesh.has_texture:
        cuv = np.asarray(mesh.uvs, np.float64)[np.asarray(mesh.uv_faces)[face_index]]
        uv = (bary[:, :, None] * cuv).sum(1)
        tex = np.asarray(mesh.texture, np.float32)
        col = _sample_texture(tex, uv)
        if col.shape[1] == 1:
            col = np.repeat(col, 3, 1)
        return col[:, :3].astype(np.float32)
    if mesh.vertex_colors is not None:
        vc = np.asarray(mesh.vertex_colors, np.float64)[:, :3]
        if vc.shape[1] == 1:
            vc = np.repeat(vc, 3, 1)
        return (bary[:, :, None] * vc[f]).sum(1).astype(np.float32)
    return np.full((len(points), 3), 0.8, np.float32)


def _grid_points(bbox, shape):
    axes = [np.linspace(bbox[0, k], bbox[1, k], shape[k]) for k in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def is_closed_manifold(faces: np.ndarray) -> bool:
    """True when every directed edge appears once and its reverse once (closed, oriented)."""
    f = np.asarray(faces, np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], 0)
    n = int(f.max()) + 1 if f.size else 1
    key = e[:, 0] * n + e[:, 1]
    rkey = e[:, 1] * n + e[:, 0]
    uniq = np.unique(key)
    return uniq.size == key.size and np.array_equal(uniq, np.unique(rkey))


def _igl_sdf(points, mesh_v, mesh_f, sign, bound=np.inf):
    import igl

    kind = {"pseudonormal": igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL,
            "winding_number": igl.SIGNED_DISTANCE_TYPE_FAST_WINDING_NUMBER}[sign]
    s, fi, c, _ = igl.signed_distance(np.ascontiguousarray(points, np.float64), mesh_v, mesh_f,
                                      sign_type=kind, lower_bound=-bound, upper_bound=bound)
    return s, fi, c


def _upsample(values, cshape, shape):
    scale = [(cshape[k] - 1) / (shape[k] - 1) for k in range(3)]
    idx = np.meshgrid(*[np.arange(shape[k]) * scale[k] for k in range(3)], indexing="ij")
    coords = np.stack([g.ravel() for g in idx])
    if values.ndim == 3:
        return ndimage.map_coordinates(values, coords, order=1, mode="nearest")
    return np.stack([ndimage.map_coordinates(values[..., ch], coords, order=1, mode="nearest")
                     for ch in range(values.shape[-1])], -1)


def mesh_sdf_grid(mesh: Mesh, bbox, resolution=128, *, beta: float = 0.0, coarse_factor: int = 8,
                  with_albedo: bool = True, sign: str = "auto"):
    """Signed distance (and surface colour) of a mesh on a vertex-centred grid over ``bbox``.

    Coarse to fine: a grid ``coarse_factor`` times coarser is computed exactly, then each level
    of twice the resolution is upsampled from the previous and recomputed exactly only where
    ``|s|`` < previous cell diagonal + 2 beta (see the module docstring).

    Args:
        mesh: (V, 3)/(F, 3) mesh; watertight for a meaningful inside (the generalised winding
            number tolerates small holes).
        bbox: (2, 3) [min, max] or a radius.
        resolution: points per axis (int or 3-tuple).
        beta: the density width the grid will be used with (widens the exact band by 2 beta).
        coarse_factor: step of the coarsest level in fine cells, a power of 2 (1 = exact everywhere).
        sign: "pseudonormal" (exact for closed oriented meshes, faster), "winding_number"
            (fast generalised winding number: robust to holes), or "auto" (the first when the
            mesh is closed and consistently oriented, else the second).
    Returns:
        (sdf (Rx, Ry, Rz) float32 negative inside, albedo (Rx, Ry, Rz, 3) float32 or None).
    """
    shape = grid_resolution(resolution)
    box = make_bbox(bbox).astype(np.float64)
    mv = np.asarray(mesh.vertices, np.float64)
    mf = np.asarray(mesh.faces, np.int64)
    if len(mf) == 0:
        raise InputError("cannot voxelize a mesh without faces")
    # Loaded meshes are split at UV seams; weld equal positions so the sign sees a closed surface
    # (face order is unchanged, so face indices still address the original corners' colours).
    mv, inverse = np.unique(mv, axis=0, return_inverse=True)
    mf = inverse.reshape(-1)[mf]
    if sign == "auto":
        sign = "pseudonormal" if is_closed_manifold(mf) else "winding_number"
    if sign not in ("pseudonormal", "winding_number"):
        raise InputError(f"sign must be 'auto', 'pseudonormal' or 'winding_number', got {sign!r}")
    cf = max(1, int(coarse_factor))
    if cf & (cf - 1):
        raise InputError(f"coarse_factor must be a power of 2, got {coarse_factor}")
    levels = []
    while cf >= 1:
        lv = tuple(max(2, -(-(r - 1) // cf) + 1) for r in shape) if cf > 1 else shape
        if min(lv) >= 4 or cf == 1:
            levels.append(lv)
        cf //= 2
    sdf = alb = prev = None
    for lv in levels:
        pts = _grid_points(box, lv)
        if prev is None:
            s, fi, c = _igl_sdf(pts, mv, mf, sign)
            sdf = s
            alb = mesh_colors_at(mesh, fi, c) if with_albedo else None
        else:
            sdf = _upsample(sdf.reshape(prev), prev, lv)
            alb = _upsample(alb.reshape(prev + (3,)), prev, lv) if with_albedo else None
            diag = float(np.linalg.norm(grid_spacing(box, prev)))
            band = np.abs(sdf) < diag + 2.0 * float(beta) + 1e-9
            s, fi, c = _igl_sdf(pts[band], mv, mf, sign, bound=2.0 * (diag + 2.0 * float(beta)) + 1e-6)
            ok = np.isfinite(s) & (fi >= 0)
            where = np.nonzero(band)[0][ok]
            sdf[where] = s[ok]
            if with_albedo:
                alb[where] = mesh_colors_at(mesh, fi[ok], c[ok])
        prev = lv
    sdf = sdf.reshape(shape).astype(np.float32)
    return sdf, (alb.reshape(shape + (3,)).astype(np.float32) if with_albedo else None)


def voxelize(mesh: Mesh, *, resolution=128, padding: float = 0.1, bbox=None, alpha: float = 50.0,
             beta: float | None = None, coarse_factor: int = 8, sign: str = "auto") -> Field:
    """A density/albedo Field from a mesh (the voxel route).

    Args:
        mesh: watertight triangle mesh, optionally textured (per-corner UVs) or vertex-coloured.
        resolution: SDF grid points per axis.
        padding: bbox margin as a fraction of the mesh's largest extent (when ``bbox`` is None).
        bbox: explicit (2, 3) bbox or radius instead.
        alpha: density scale (the surface sits at alpha / 2; 50 matches threshold 25).
        beta: density transition width; default one grid spacing.
        coarse_factor, sign: see ``mesh_sdf_grid``.
    Returns:
        Field with ``fn = voxel_field_fn`` and params {sdf, albedo, bbox, alpha, beta}.
    """
    v = np.asarray(mesh.vertices, np.float64)
    if len(v) == 0:
        raise InputError("cannot voxelize an empty mesh")
    if bbox is None:
        lo, hi = v.min(0), v.max(0)
        pad = float(padding) * float((hi - lo).max()) + 1e-6
        box = make_bbox(np.stack([lo - pad, hi + pad]))
    else:
        box = make_bbox(bbox)
    shape = grid_resolution(resolution)
    h = float(grid_spacing(box, shape).max())
    b = h if beta is None else float(beta)
    if b <= 0:
        raise InputError(f"beta must be positive, got {beta}")
    sdf, alb = mesh_sdf_grid(mesh, box, shape, beta=b, coarse_factor=coarse_factor, sign=sign)
    params = {"sdf": jnp.asarray(sdf), "albedo": jnp.asarray(alb), "bbox": jnp.asarray(box),
              "alpha": jnp.float32(alpha), "beta": jnp.float32(b)}
    return Field(voxel_field_fn, params, jnp.asarray(box))
