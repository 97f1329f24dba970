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
from sculptjax.raster.antialias import antialias_topology, antialias_view
from sculptjax.raster.binning import RasterPlan, raster_plan
from sculptjax.raster.clip import map_views, per_view_tables, triangle_setup
from sculptjax.raster.compact import compaction, pass_setup, pass_slots
from sculptjax.raster.planes import attribute_planes, eval_planes
from sculptjax.raster.scene_arrays import RenderLayout, SceneArrays, clip_vertices, corner_values, scene_layout
from sculptjax.raster.validate import MAX_RESOLUTION
from sculptjax.raster.zbuffer import visibility
from sculptjax.raster.texture import texture

__all__ = ["RenderResult", "RenderPrecompute", "render", "render_precompute", "control_depth_map",
           "uv_clip_positions", "write_render_outputs", "SHADINGS", "RENDER_OUTPUTS"]

SHADINGS = ("albedo", "official")
RENDER_OUTPUTS = ("rgb", "mask", "depth", "normals", "control_depth")
AMBIENT = 0.1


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
        pos = jax.vmap(lambda c: clip_vertices(scene, c))(camera)
    else:
        pos = clip_vertices(scene, camera)
    plan = raster_plan(pos, faces, (camera.height, camera.width), cull_backfaces=cull_backfaces,
                       headroom=headroom)
    return RenderPrecompute(jnp.asarray(faces), antialias_topology(faces), plan)


def _full_planes(lay: RenderLayout, arr: SceneArrays, pos, hom=True):
    """The setup of all triangles of one view and their attribute planes (None if none are needed)."""
    setup = triangle_setup(pos, arr.faces, lay.height, lay.width, lay.cull_backfaces, homogeneous=hom)
    planes = attribute_planes(setup, corner_values(lay, arr, arr.faces, arr.uv_faces)) if lay.need_planes else None
    return setup, planes


def _view_tables(lay: RenderLayout, arr: SceneArrays, pos, hom):
    """Per-triangle work of one view: (pos, compaction, ids, setup, planes); compaction and ids
    are None without a compaction capacity (``compact.py``)."""
    F, cap = arr.faces.shape[0], lay.plan.compact
    if not 0 < cap < F:
        return (pos, None, None) + _full_planes(lay, arr, pos, hom)
    comp = compaction(pos, arr.faces, lay.cull_backfaces)
    setup, ids = pass_setup(pos, arr.faces, comp, 0, cap, lay.height, lay.width, lay.cull_backfaces, hom)
    if not lay.need_planes:  # e.g. outputs=('mask',)
        return pos, comp, ids, setup, None
    rows = jnp.minimum(ids[:-1], F - 1)
    uv_rows = arr.uv_faces[rows] if lay.textured else None
    return pos, comp, ids, setup, attribute_planes(setup, corner_values(lay, arr, arr.faces[rows], uv_rows))


def _visible_values(lay: RenderLayout, arr: SceneArrays, pos, comp, ids, setup, planes):
    """Visibility and the planes' values at every pixel of one view: (tri (H, W), zw (H*W,),
    values (H, W, C) or None, plane depth (H, W) or None)."""
    h, w, plan = lay.height, lay.width, lay.plan
    F, cap = arr.faces.shape[0], plan.compact
    more = None
    if comp is not None:
        more = ((comp.count - 1) // cap,
                lambda q: pass_setup(pos, arr.faces, comp, q, cap, h, w, lay.cull_backfaces))
    tri, zw, _ = visibility(jax.lax.stop_gradient(setup), h, w, plan, ids, F, more)
    tri = tri.reshape(h, w)
    if planes is None:
        return tri, zw, None, None
    if comp is None:
        return (tri, zw) + eval_planes(planes, tri)
    slots, overflow = pass_slots(comp, tri, cap)
    # a visible triangle outside pass 0: its attributes from the planes of all of them
    values, plane_depth = jax.lax.cond(overflow, lambda: eval_planes(_full_planes(lay, arr, pos)[1], tri),
                                       lambda: eval_planes(planes, slots))
    return tri, zw, values, plane_depth


def _shade(lay: RenderLayout, arr: SceneArrays, scene: Scene, cam: Camera, attr, n, tri, hit, zw, pos):
    """The rgb of one view: albedo (textures over vertex colours), shading, background,
    antialiasing, clipped to [0, 1]. hit: (H, W) where a triangle is visible (tri >= 0)."""
    h, w = lay.height, lay.width
    # vertex colours only where some object has no texture
    albedo = attr.get("colors")
    uv = attr.get("uv")
    for k in lay.textured:
        tex = scene.objects[k].mesh.texture
        tex = tex[..., :3] if tex.shape[2] >= 3 else jnp.repeat(tex, 3, axis=2)
        sample = texture(tex, uv, filter="linear", wrap="repeat")
        in_k = (tri >= lay.f_off[k]) & (tri < lay.f_off[k + 1])
        albedo = sample if albedo is None else jnp.where(in_k[..., None], sample, albedo)
    if lay.shading == "official":
        l = cam.position - attr["position"]
        l = l / jnp.maximum(jnp.linalg.norm(l, axis=-1, keepdims=True), 1e-12)
        ndl = jnp.maximum(jnp.sum(n * l, -1, keepdims=True), 0.0)
        rgb_obj = albedo * jnp.minimum(1.0, AMBIENT + ndl)
    else:
        rgb_obj = albedo
    bg = scene.background if scene.background is not None else jnp.zeros((h, w, 3), jnp.float32)
    rgb = jnp.where(hit[..., None], rgb_obj, bg)
    if lay.aa:
        rgb = antialias_view(rgb, tri, zw.reshape(h, w), pos, arr.faces, arr.topo)
    return jnp.clip(rgb, 0.0, 1.0)


def _render_view(lay: RenderLayout, arr: SceneArrays, scene: Scene, args) -> RenderResult:
    """One view: visibility, the attributes at each pixel, then the asked-for outputs."""
    cam, pos, comp, ids, setup, planes = args
    tri, zw, values, plane_depth = _visible_values(lay, arr, pos, comp, ids, setup, planes)
    hit = tri >= 0
    mask = hit.astype(jnp.float32)
    attr, k = {}, 0
    for name, c in lay.channels:
        attr[name] = values[..., k:k + c]
        k += c
    n = depth = rgb = control = None
    if lay.want_normals:
        n = attr["normals"]
        n = n / jnp.maximum(jnp.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
        n = jnp.where(hit[..., None], n, 0.0)
    if lay.want_depth:
        depth = plane_depth
        if "control_depth" in lay.outputs:
            control = control_depth_map(depth, mask)
    if lay.want_rgb:
        rgb = _shade(lay, arr, scene, cam, attr, n, tri, hit, zw, pos)
    keep = lambda name, value: value if name in lay.outputs else None
    return RenderResult(keep("rgb", rgb), keep("mask", mask), keep("depth", depth), keep("normals", n), control)


@partial(jax.jit, static_argnames=("shading", "aa", "cull_backfaces", "plan", "outputs"))
def _render_jit(scene: Scene, camera: Camera, faces, topo, shading, aa, cull_backfaces, plan,
                outputs=RENDER_OUTPUTS):
    lay, arr = scene_layout(scene, camera, faces, topo, shading, aa, cull_backfaces, plan, outputs)
    # As in rasterize: the per-triangle tables of every view are computed before the loop over
    # views, so the per-pixel passes inside it read materialised tables (XLA:CPU would otherwise
    # fuse the setup into each gather and repeat it per gathered value).
    cams = camera if _is_batched(camera) else jax.tree_util.tree_map(lambda a: a[None], camera)
    pos = jax.vmap(lambda c: clip_vertices(scene, c))(cams)
    tables = per_view_tables(lambda a, p, hom: _view_tables(lay, a, p, hom), pos, arr)
    out = map_views(partial(_render_view, lay, arr, scene), (cams,) + tables)  # one view at a time: see rasterize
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
