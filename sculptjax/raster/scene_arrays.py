"""What ``render`` reads from a Scene: the objects concatenated into one triangle list.

Notation: K objects, V = sum of their vertices, F = sum of their faces, T texture coordinates.
``scene_layout`` gives the static side of one compiled render (``RenderLayout``: options, the
per-pixel attribute channels, where each object's faces start) and the concatenated per-vertex
arrays (``SceneArrays``); ``corner_values`` gathers the channels at the corners of a list of
triangles for the attribute planes (``planes``).
"""

from __future__ import annotations

from typing import NamedTuple, Optional, Tuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from sculptjax.core.camera import Camera
from sculptjax.core.scene import Scene
from sculptjax.raster.binning import RasterPlan

__all__ = ["DEFAULT_ALBEDO", "RenderLayout", "SceneArrays", "scene_layout", "corner_values", "world_vertices",
           "clip_vertices", "vertex_normals"]

DEFAULT_ALBEDO = 0.7


def world_vertices(scene: Scene) -> Float[Array, "V 3"]:
    """(V, 3) world positions of every object's vertices, concatenated in object order."""
    verts = []
    for o in scene.objects:
        t = o.transform
        verts.append(o.mesh.vertices @ t[:3, :3].T + t[:3, 3])
    return jnp.concatenate(verts, 0)


@jax.jit  # one program when called eagerly (render_precompute), not one per array operation
def clip_vertices(scene: Scene, cam: Camera) -> Float[Array, "V 4"]:
    """(V, 4) clip positions of every object's vertices: one (V_k, 4) x (4, 4) product per object
    with the camera's projection and the object's transform composed (cheaper than the world
    positions as an extra (V_k, 3) x (3, 3) product first)."""
    proj = cam.full_projection()
    out = []
    for o in scene.objects:
        t = o.transform
        affine = jnp.concatenate([t[:3], jnp.array([[0.0, 0.0, 0.0, 1.0]], t.dtype)], 0)
        v = o.mesh.vertices
        out.append(jnp.concatenate([v, jnp.ones_like(v[:, :1])], -1) @ (proj @ affine).T)
    return jnp.concatenate(out, 0)


def vertex_normals(verts: Float[Array, "V 3"], faces: Int[Array, "F 3"]) -> Float[Array, "V 3"]:
    """(V, 3) unit area-weighted vertex normals."""
    v0, v1, v2 = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    fn = jnp.cross(v1 - v0, v2 - v0)  # area weighted
    vn = jnp.zeros_like(verts)
    for k in range(3):
        vn = vn.at[faces[:, k]].add(fn)
    return vn / jnp.maximum(jnp.linalg.norm(vn, axis=-1, keepdims=True), 1e-12)


class RenderLayout(NamedTuple):
    """The static side of one compiled render: options, what to compute, where objects sit.

    channels: ((name, size), ...) the per-pixel attributes read from the attribute planes;
    textured: indices of the textured objects; f_off: each object's first face in the
    concatenated face list (and the total at the end).
    """

    height: int
    width: int
    shading: str
    aa: bool
    cull_backfaces: bool
    plan: RasterPlan
    outputs: Tuple[str, ...]
    want_rgb: bool
    want_normals: bool
    want_depth: bool
    channels: Tuple[Tuple[str, int], ...]
    textured: Tuple[int, ...]
    f_off: Tuple[int, ...]

    @property
    def need_planes(self) -> bool:
        return bool(self.channels) or self.want_depth  # the planes' first rows give the depth


class SceneArrays(NamedTuple):
    """The concatenated scene: faces (F, 3), antialiasing topology (F, 3), and the per-vertex
    attributes the channels read (None where unused): world positions, unit normals, colours
    (V, 3 each), uvs (T, 2) with uv_faces (F, 3)."""

    faces: Int[Array, "F 3"]
    topo: Int[Array, "F 3"]
    verts: Optional[Float[Array, "V 3"]]
    normals: Optional[Float[Array, "V 3"]]
    colors: Float[Array, "V 3"]
    uvs: Optional[Float[Array, "T 2"]]
    uv_faces: Optional[Int[Array, "F 3"]]


def scene_layout(scene: Scene, camera: Camera, faces, topo, shading, aa, cull_backfaces, plan, outputs):
    """The static layout of a render and the concatenated attributes of the scene's objects."""
    want_rgb = "rgb" in outputs
    want_normals = "normals" in outputs or (want_rgb and shading == "official")
    want_depth = "depth" in outputs or "control_depth" in outputs
    verts = world_vertices(scene) if want_normals or (want_rgb and shading == "official") else None
    normals_v = vertex_normals(verts, faces) if want_normals else None
    f_off = [0]
    for o in scene.objects:
        f_off.append(f_off[-1] + o.mesh.faces.shape[0])
    colors = []
    for o in scene.objects:
        vc = o.mesh.vertex_colors
        if vc is None:
            colors.append(jnp.full((o.mesh.vertices.shape[0], 3), DEFAULT_ALBEDO, jnp.float32))
        else:
            colors.append(vc[:, :3] if vc.shape[1] >= 3 else jnp.repeat(vc[:, :1], 3, 1))
    colors = jnp.concatenate(colors, 0)
    textured = tuple(k for k, o in enumerate(scene.objects) if want_rgb and o.mesh.texture is not None)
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
    channels = tuple((name, size) for name, size, on in (
        ("normals", 3, want_normals),
        ("colors", 3, want_rgb and len(textured) < len(scene.objects)),  # vertex colours
        ("uv", 2, bool(textured)), ("position", 3, want_rgb and shading == "official")) if on)
    layout = RenderLayout(camera.height, camera.width, shading, aa, cull_backfaces, plan, outputs, want_rgb,
                     want_normals, want_depth, channels, textured, tuple(f_off))
    return layout, SceneArrays(faces, topo, verts, normals_v, colors, uvs, uv_faces)


def corner_values(lay: RenderLayout, arr: SceneArrays, fcs, uv_fcs):
    """(C, 3, len(fcs)) every channel at the corners of the triangles ``fcs`` (uv: ``uv_fcs``)."""
    if not lay.channels:
        return None
    values = {"normals": arr.normals, "colors": arr.colors, "uv": arr.uvs, "position": arr.verts}
    at_corners = lambda attr, f_: attr.T[:, f_.T]
    return jnp.concatenate([at_corners(values[name], uv_fcs if name == "uv" else fcs)
                            for name, _ in lay.channels], 0)
