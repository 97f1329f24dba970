"""``render``: a Scene to RGB, mask, depth, normals and the depth-ControlNet map, in one jit.

Notation: K objects, V = sum of their vertices, F = sum of their faces, H x W pixels, B views.
All objects are concatenated into one triangle list before rasterization, so they occlude each
other exactly (one z-buffer). Shading modes:
    'albedo'   : the texture (bilinear) or vertex colour, unlit; mid-grey 0.7 when a mesh has neither.
    'official' : albedo * min(1, 0.1 + max(0, n . l)), ambient 0.1 plus a point light at the camera
                 (l = unit vector from the surface point to the camera centre, n the interpolated
                 vertex normal), the look of the official Image Sculpting coarse render.
Outputs follow docs/architecture.md: depth is camera-space z (> 0), 0 on background; control_depth is the
inverse depth min-max normalised over the object pixels (nearest 1, farthest 0), background 0.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from sculptjax.core.camera import Camera
from sculptjax.core.scene import Scene
from sculptjax.errors import InputError
from sculptjax.raster.antialias import _one as _antialias_one
from sculptjax.raster.antialias import antialias_topology
from sculptjax.raster.binning import RasterPlan, raster_plan
from sculptjax.raster.clip import triangle_setup
from sculptjax.raster.compact import compaction, pass_setup, pass_slots
from sculptjax.raster.planes import attribute_planes, eval_planes
from sculptjax.raster.rasterize import MAX_RESOLUTION, _per_view_tables, _visibility
from sculptjax.raster.texture import texture

__all__ = ["RenderResult", "RenderPrecompute", "render", "render_precompute", "control_depth_map",
           "uv_clip_positions", "write_render_outputs", "SHADINGS", "RENDER_OUTPUTS"]

SHADINGS = ("albedo", "official")
RENDER_OUTPUTS = ("rgb", "mask", "depth", "normals", "control_depth")
AMBIENT = 0.1
DEFAULT_ALBEDO = 0.7


class RenderResult(NamedTuple):
    """Rendered channels (a leading B axis when the camera is batched).

    Fields:
        rgb: (H, W, 3) colour in [0, 1] composited over the scene background (black if none).
        mask: (H, W) 1.0 where an object covers the pixel centre, else 0.0.
        depth: (H, W) camera-space z (distance along the viewing axis), 0 on background.
        normals: (H, W, 3) unit world-space surface normals (interpolated vertex normals), 0 on
            background.
        control_depth: (H, W) normalised inverse depth (see ``control_depth_map``).
    A field is None when ``render(..., outputs=...)`` did not ask for it (it is not computed).
    """

    rgb: Optional[Float[Array, "*B H W 3"]]
    mask: Optional[Float[Array, "*B H W"]]
    depth: Optional[Float[Array, "*B H W"]]
    normals: Optional[Float[Array, "*B H W 3"]]
    control_depth: Optional[Float[Array, "*B H W"]]


class RenderPrecompute(NamedTuple):
    """Reusable data for rendering one scene topology: keep it fixed and nothing re-compiles.

    Fields: faces (F, 3) int32 of all objects (offset into the concatenated vertices),
    topology (F, 3) int32 edge adjacency for antialiasing, plan the rasterizer capacities.
    """

    faces: Int[Array, "F 3"]
    topology: Int[Array, "F 3"]
    plan: RasterPlan


def uv_clip_positions(uvs: Float[Array, "T 2"]) -> Float[Array, "T 4"]:
    """Clip positions (2u - 1, 2v - 1, 0, 1) that rasterize a mesh in UV space (texture baking).

    With the rasterizer's pixel convention, image row 0 is v = 1, as in ``texture``.
    """
    uvs = jnp.asarray(uvs, jnp.float32)
    if uvs.ndim != 2 or uvs.shape[1] != 2:
        raise InputError(f"uvs must have shape (T, 2), got {uvs.shape}")
    return jnp.concatenate([2 * uvs - 1, jnp.zeros_like(uvs[:, :1]), jnp.ones_like(uvs[:, :1])], -1)


def control_depth_map(depth: Float[Array, "*B H W"], mask: Float[Array, "*B H W"]) -> Float[Array, "*B H W"]:
    """Inverse depth min-max normalised over the pixels where mask > 0 (per view), background 0."""
    m = mask > 0
    inv = jnp.where(m, 1.0 / jnp.where(m, depth, 1.0), 0.0)
    axes = (-2, -1)
    lo = jnp.min(jnp.where(m, inv, jnp.inf), axis=axes, keepdims=True)
    hi = jnp.max(jnp.where(m, inv, -jnp.inf), axis=axes, keepdims=True)
    span = hi - lo
    ok = jnp.isfinite(span) & (span > 0)
    out = (inv - jnp.where(jnp.isfinite(lo), lo, 0.0)) / jnp.where(ok, span, 1.0)
    out = jnp.where(ok, out, 1.0)  # a flat object (single depth) maps to 1
    return jnp.where(m, out, 0.0)


# --------------------------------------------------------------------------- helpers
def _world_vertices(scene: Scene):
    verts = []
    for o in scene.objects:
        t = o.transform
        verts.append(o.mesh.vertices @ t[:3, :3].T + t[:3, 3])
    return jnp.concatenate(verts, 0)


def _clip_vertices(scene: Scene, cam: Camera):
    """(V, 4) clip positions of every object's vertices: one (V_k, 4) x (4, 4) product per object
    with the camera's projection and the object's transform composed (the world positions as an
    extra (V_k, 3) x (3, 3) product took ~0.9 ms at V = 5e4, the clip product ~0.1 ms)."""
    proj = cam.full_projection()
    out = []
    for o in scene.objects:
        t = o.transform
        affine = jnp.concatenate([t[:3], jnp.array([[0.0, 0.0, 0.0, 1.0]], t.dtype)], 0)
        v = o.mesh.vertices
        out.append(jnp.concatenate([v, jnp.ones_like(v[:, :1])], -1) @ (proj @ affine).T)
    return jnp.concatenate(out, 0)


def _vertex_normals(verts, faces):
    v0, v1, v2 = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    fn = jnp.cross(v1 - v0, v2 - v0)  # area weighted
    vn = jnp.zeros_like(verts)
    for k in range(3):
        vn = vn.at[faces[:, k]].add(fn)
    return vn / jnp.maximum(jnp.linalg.norm(vn, axis=-1, keepdims=True), 1e-12)


def _is_batched(camera: Camera) -> bool:
    return jnp.ndim(camera.fx) == 1


def _check_scene(scene: Scene, camera: Camera):
    if not isinstance(scene, Scene):
        raise InputError(f"scene must be a sculptjax.core.Scene, got {type(scene).__name__}")
    if not scene.objects:
        raise InputError("scene has no objects to render")
    if not isinstance(camera, Camera):
        raise InputError(f"camera must be a sculptjax.core.Camera, got {type(camera).__name__}")
    if max(camera.width, camera.height) > MAX_RESOLUTION:
        raise InputError(f"camera size {camera.width}x{camera.height} exceeds {MAX_RESOLUTION}")
    for k, o in enumerate(scene.objects):
        tex = o.mesh.texture
        if tex is not None and (tex.ndim != 3 or tex.shape[2] not in (1, 3, 4)):
            raise InputError(f"scene object {k} ({o.name}): texture must be (H, W, C) with C in 1, 3, 4, "
                             f"got {tex.shape}")
        if tex is not None and o.mesh.uvs is None:
            raise InputError(f"scene object {k} ({o.name}) has a texture but no uvs/uv_faces")


def render_precompute(scene: Scene, camera: Optional[Camera] = None, *, cull_backfaces: bool = False,
                      headroom: float = 1.25) -> RenderPrecompute:
    """Concatenate the scene's faces, build the antialiasing topology and measure a raster plan.

    The plan is measured for ``camera`` (or the scene camera; a batched camera measures every
    view); reuse the result for other cameras and vertex positions of the same topology.
    """
    camera = scene.camera if camera is None else camera
    _check_scene(scene, camera)
    offs, faces = 0, []
    for o in scene.objects:
        faces.append(np.asarray(o.mesh.faces, np.int64) + offs)
        offs += int(o.mesh.vertices.shape[0])
    faces = np.concatenate(faces, 0).astype(np.int32)
    if _is_batched(camera):
        pos = jax.vmap(lambda c: _clip_vertices(scene, c))(camera)
    else:
        pos = _clip_vertices(scene, camera)
    plan = raster_plan(pos, faces, (camera.height, camera.width), cull_backfaces=cull_backfaces,
                       headroom=headroom)
    return RenderPrecompute(jnp.asarray(faces), antialias_topology(faces), plan)


@partial(jax.jit, static_argnames=("shading", "aa", "cull_backfaces", "plan", "outputs"))
def _render_jit(scene: Scene, camera: Camera, faces, topo, shading, aa, cull_backfaces, plan,
                outputs=RENDER_OUTPUTS):
    h, w = camera.height, camera.width
    want_rgb = "rgb" in outputs
    want_normals = "normals" in outputs or (want_rgb and shading == "official")
    want_depth = "depth" in outputs or "control_depth" in outputs
    verts = _world_vertices(scene) if want_normals or (want_rgb and shading == "official") else None
    normals_v = _vertex_normals(verts, faces) if want_normals else None

    # Static layout of the objects in the concatenated arrays.
    f_off, v_off = [0], [0]
    for o in scene.objects:
        f_off.append(f_off[-1] + o.mesh.faces.shape[0])
        v_off.append(v_off[-1] + o.mesh.vertices.shape[0])
    colors = []
    for o in scene.objects:
        vc = o.mesh.vertex_colors
        if vc is None:
            colors.append(jnp.full((o.mesh.vertices.shape[0], 3), DEFAULT_ALBEDO, jnp.float32))
        else:
            colors.append(vc[:, :3] if vc.shape[1] >= 3 else jnp.repeat(vc[:, :1], 3, 1))
    colors = jnp.concatenate(colors, 0)
    textured = [k for k, o in enumerate(scene.objects) if want_rgb and o.mesh.texture is not None]
    uvs = uv_faces = None
    if textured:
        uvs, uv_faces, t_off = [], [], 0
        for k, o in enumerate(scene.objects):
            if k in textured:
                uvs.append(o.mesh.uvs)
                uv_faces.append(o.mesh.uv_faces + t_off)
                t_off += o.mesh.uvs.shape[0]
            else:
                uv_faces.append(jnp.zeros((o.mesh.faces.shape[0], 3), jnp.int32))
        uvs = jnp.concatenate(uvs, 0)
        uv_faces = jnp.concatenate(uv_faces, 0)

    # The per-pixel attributes, each with its channel count; every one comes from a single
    # pass over plane coefficients of the visible triangle (``planes``), not from barycentrics
    # plus a gather of corner values per attribute. Depth needs none: it is the inverse of the
    # planes' 1 / w denominator.
    channels = [(name, size) for name, size, on in (
        ("normals", 3, want_normals),
        ("colors", 3, want_rgb and len(textured) < len(scene.objects)),  # vertex colours
        ("uv", 2, bool(textured)), ("position", 3, want_rgb and shading == "official")) if on]

    def corner_values(pos, fcs, uv_fcs):
        """(C, 3, len(fcs)) every channel at the corners of the triangles ``fcs`` (uv: ``uv_fcs``)."""
        at_corners = lambda attr, f_: attr.T[:, f_.T]
        values = {"normals": lambda: normals_v, "colors": lambda: colors, "uv": lambda: uvs,
                  "position": lambda: verts}
        if not channels:
            return None
        return jnp.concatenate([at_corners(values[name](), uv_fcs if name == "uv" else fcs)
                                for name, _ in channels], 0)

    need_planes = bool(channels) or want_depth  # the planes' first rows give the depth

    def full_planes(pos, hom=True):
        setup = triangle_setup(pos, faces, h, w, cull_backfaces, homogeneous=hom)
        return setup, (attribute_planes(setup, corner_values(pos, faces, uv_faces)) if need_planes else None)

    F, cap = faces.shape[0], plan.compact
    compact = 0 < cap < F

    def tables(pos, hom):
        """Per-triangle work of one view: compaction, setup, attribute planes."""
        if not compact:
            return (pos, None, None) + full_planes(pos, hom)
        comp = compaction(pos, faces, cull_backfaces)
        setup, ids = pass_setup(pos, faces, comp, 0, cap, h, w, cull_backfaces, hom)
        if not need_planes:  # e.g. outputs=('mask',)
            return pos, comp, ids, setup, None
        rows = jnp.minimum(ids[:-1], F - 1)
        uv_rows = uv_faces[rows] if textured else None
        return pos, comp, ids, setup, attribute_planes(setup, corner_values(pos, faces[rows], uv_rows))

    def view(args):
        cam, pos, comp, ids, setup, planes = args
        more = None
        if compact:
            more = ((comp.count - 1) // cap, lambda q: pass_setup(pos, faces, comp, q, cap, h, w, cull_backfaces))
        tri, zw, _ = _visibility(jax.lax.stop_gradient(setup), h, w, plan, ids, F, more)
        tri = tri.reshape(h, w)
        if planes is None:
            values = plane_depth = None
        elif not compact:
            values, plane_depth = eval_planes(planes, tri)
        else:
            slots, overflow = pass_slots(comp, tri, cap)
            # a visible triangle outside pass 0: its attributes from the planes of all of them
            values, plane_depth = jax.lax.cond(overflow, lambda: eval_planes(full_planes(pos)[1], tri),
                                               lambda: eval_planes(planes, slots))
        hit = tri >= 0
        mask = hit.astype(jnp.float32)
        attr, k = {}, 0
        for name, c in channels:
            attr[name] = values[..., k:k + c]
            k += c
        n = depth = rgb = control = None
        if want_normals:
            n = attr["normals"]
            n = n / jnp.maximum(jnp.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
            n = jnp.where(hit[..., None], n, 0.0)
        if want_depth:
            depth = plane_depth
            if "control_depth" in outputs:
                control = control_depth_map(depth, mask)
        if want_rgb:
            # vertex colours only where some object has no texture
            albedo = attr.get("colors")
            uv = attr.get("uv")
            for k in textured:
                tex = scene.objects[k].mesh.texture
                tex = tex[..., :3] if tex.shape[2] >= 3 else jnp.repeat(tex, 3, axis=2)
                sample = texture(tex, uv, filter="linear", wrap="repeat")
                in_k = (tri >= f_off[k]) & (tri < f_off[k + 1])
                albedo = sample if albedo is None else jnp.where(in_k[..., None], sample, albedo)
            if shading == "official":
                l = cam.position - attr["position"]
                l = l / jnp.maximum(jnp.linalg.norm(l, axis=-1, keepdims=True), 1e-12)
                ndl = jnp.maximum(jnp.sum(n * l, -1, keepdims=True), 0.0)
                rgb_obj = albedo * jnp.minimum(1.0, AMBIENT + ndl)
            else:
                rgb_obj = albedo
            bg = scene.background if scene.background is not None else jnp.zeros((h, w, 3), jnp.float32)
            rgb = jnp.where(hit[..., None], rgb_obj, bg)
            if aa:
                rgb = _antialias_one(rgb, tri, zw.reshape(h, w), pos, faces, topo)
            rgb = jnp.clip(rgb, 0.0, 1.0)
        keep = lambda name, value: value if name in outputs else None
        return RenderResult(keep("rgb", rgb), keep("mask", mask), keep("depth", depth),
                            keep("normals", n), control)

    # As in _rasterize_jit: the per-triangle tables of every view are computed before the loop
    # over views, so the per-pixel passes inside it read materialised tables (XLA:CPU would
    # otherwise fuse the setup into each gather and repeat it per gathered value).
    cams = camera if _is_batched(camera) else jax.tree_util.tree_map(lambda a: a[None], camera)
    pos = jax.vmap(lambda c: _clip_vertices(scene, c))(cams)
    out = jax.lax.map(view, (cams,) + _per_view_tables(tables, pos))  # one view at a time: see _rasterize_jit
    return out if _is_batched(camera) else jax.tree_util.tree_map(lambda a: a[0], out)


def render(scene: Scene, camera: Optional[Camera] = None, *, shading: str = "albedo",
           antialias: bool = True, cull_backfaces: bool = False,
           precomputed: Optional[RenderPrecompute] = None,
           outputs: Sequence[str] = RENDER_OUTPUTS) -> RenderResult:
    """Render every object of ``scene`` from ``camera`` (default: the scene's camera).

    Args:
        scene: objects (meshes with transforms), camera and optional (H, W, 3) background.
        camera: overrides scene.camera; a batched Camera (leading axis on its traced fields, e.g.
            from ``sample_spherical_cameras``) renders B views in one call.
        shading: 'albedo' or 'official' (see the module notes).
        antialias: analytic silhouette antialiasing of rgb (``antialias``).
        cull_backfaces: skip back-facing triangles (same image for closed meshes, faster).
        precomputed: ``render_precompute(scene)``; computed here when None. Pass it for camera or
            vertex sweeps: with a fixed precompute the compiled program is reused.
        outputs: which of RENDER_OUTPUTS to compute (default all); the others are None in the
            result and cost nothing (e.g. ('rgb', 'mask', 'depth') skips the normals).

    Returns:
        RenderResult (see its docstring). Differentiable in vertices, transforms, textures,
        colours, background and camera (through the attribute planes of the visible triangles,
        texture and antialias).
    """
    if shading not in SHADINGS:
        raise InputError(f"shading must be one of {SHADINGS}, got {shading!r}")
    if isinstance(outputs, str) or not set(outputs) or not set(outputs) <= set(RENDER_OUTPUTS):
        raise InputError(f"outputs must be a non-empty sequence of {RENDER_OUTPUTS}, got {outputs!r}")
    camera = scene.camera if camera is None else camera
    _check_scene(scene, camera)
    if scene.background is not None and scene.background.shape[:2] != (camera.height, camera.width):
        raise InputError(f"background is {scene.background.shape[1]}x{scene.background.shape[0]} but "
                         f"the camera renders {camera.width}x{camera.height}")
    if precomputed is None:
        precomputed = render_precompute(scene, camera, cull_backfaces=cull_backfaces)
    elif not isinstance(precomputed, RenderPrecompute):
        raise InputError("precomputed must come from render_precompute(scene)")
    n_faces = sum(int(o.mesh.faces.shape[0]) for o in scene.objects)
    if precomputed.faces.shape[0] != n_faces:
        raise InputError(f"precomputed is for {precomputed.faces.shape[0]} faces, the scene has {n_faces}")
    for k, o in enumerate(scene.objects):
        v = o.mesh.vertices
        if not isinstance(v, jax.core.Tracer) and not np.isfinite(np.asarray(v)).all():
            raise InputError(f"scene object {k} ({o.name}) has NaN or inf vertices")
    outputs = tuple(o for o in RENDER_OUTPUTS if o in set(outputs))  # one compiled variant per set
    return _render_jit(scene, camera, precomputed.faces, precomputed.topology, shading,
                       bool(antialias), bool(cull_backfaces), precomputed.plan, outputs)


def write_render_outputs(result: RenderResult, out_dir) -> dict:
    """Write rgb.png, mask.png, depth.exr and control_depth.png of a single-view result, atomically.

    Returns {name: path}. Images are written through ``sculptjax.io`` (temporary name, then rename).
    """
    from pathlib import Path

    from sculptjax.io.depth import save_depth_exr
    from sculptjax.io.images import save_image

    missing = [k for k in ("rgb", "mask", "depth", "control_depth") if getattr(result, k) is None]
    if missing:
        raise InputError(f"write_render_outputs needs {missing}: render them (outputs=...)")
    if result.rgb.ndim != 3:
        raise InputError(f"write_render_outputs takes one view, got rgb of shape {result.rgb.shape}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return {
        "rgb": str(save_image(out / "rgb.png", np.asarray(result.rgb))),
        "mask": str(save_image(out / "mask.png", np.asarray(result.mask))),
        "depth": str(save_depth_exr(out / "depth.exr", np.asarray(result.depth))),
        "control_depth": str(save_image(out / "control_depth.png", np.asarray(result.control_depth))),
    }
