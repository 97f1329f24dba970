"""Composition and serial addition: insert meshes (files, primitives, other reconstructions) into
a scene with their own transforms, and merge a scene's objects into one textured mesh.

``merge_meshes`` packs the objects' textures side by side into one atlas (heights resized to the
tallest, UVs remapped), so a composed scene can be saved as a single OBJ/GLB; objects without a
texture get a small patch of their vertex colour (mean) or mid-grey.
"""

from __future__ import annotations

from typing import Sequence

import jax.numpy as jnp
import numpy as np
import trimesh

from sculptjax.core.mesh import Mesh
from sculptjax.core.scene import SceneObject
from sculptjax.errors import InputError

__all__ = ["add_object", "primitive_mesh", "merge_meshes", "PRIMITIVES"]

PRIMITIVES = ("box", "sphere", "cylinder", "cone", "torus")


def primitive_mesh(kind: str, size: float = 0.2, color=(0.8, 0.3, 0.2)) -> Mesh:
    """A closed primitive of half-extent ``size`` centred at the origin, with a vertex colour."""
    if size <= 0:
        raise InputError(f"primitive size must be positive, got {size}")
    if kind == "box":
        tm = trimesh.creation.box(extents=(2 * size,) * 3)
    elif kind == "sphere":
        tm = trimesh.creation.icosphere(subdivisions=3, radius=size)
    elif kind == "cylinder":
        tm = trimesh.creation.cylinder(radius=size, height=2 * size, sections=32)
    elif kind == "cone":
        tm = trimesh.creation.cone(radius=size, height=2 * size, sections=32)
        tm.apply_translation((0, 0, -size))
    elif kind == "torus":
        tm = trimesh.creation.torus(major_radius=size * 0.7, minor_radius=size * 0.3)
    else:
        raise InputError(f"unknown primitive {kind!r}; use one of {PRIMITIVES} or a mesh file")
    c = np.broadcast_to(np.asarray(color, np.float32), (len(tm.vertices), 3))
    return Mesh.create(tm.vertices, tm.faces, vertex_colors=c)


def add_object(objects: Sequence[SceneObject], mesh: Mesh, transform=None, name: str | None = None):
    """Return ``objects`` with ``mesh`` appended under a 4x4 object-to-world ``transform``."""
    T = jnp.eye(4, dtype=jnp.float32) if transform is None else jnp.asarray(transform, jnp.float32)
    if T.shape != (4, 4) or not bool(jnp.all(jnp.isfinite(T))):
        raise InputError(f"an added object needs a finite 4x4 transform, got shape {T.shape}")
    return tuple(objects) + (SceneObject(mesh, T, name or f"object{len(objects)}"),)


def _patch(mesh: Mesh, size: int = 8) -> np.ndarray:
    if mesh.vertex_colors is not None:
        c = np.asarray(mesh.vertex_colors, np.float32)[:, :3].mean(0)
    else:
        c = np.full(3, 0.7, np.float32)
    return np.broadcast_to(c, (size, size, 3)).copy()


def _resize(img: np.ndarray, h: int) -> np.ndarray:
    if img.shape[0] == h:
        return img
    from PIL import Image

    w = max(1, round(img.shape[1] * h / img.shape[0]))
    chans = [np.asarray(Image.fromarray(img[..., k].astype(np.float32), mode="F").resize((w, h), Image.BILINEAR))
             for k in range(img.shape[2])]
    return np.stack(chans, -1)


def merge_meshes(objects: Sequence[SceneObject]) -> Mesh:
    """One world-space Mesh with a packed texture atlas from several placed objects."""
    if not objects:
        raise InputError("nothing to merge: the scene has no objects")
    if len(objects) == 1 and np.allclose(np.asarray(objects[0].transform), np.eye(4)):
        return objects[0].mesh
    meshes = [o.world_mesh() for o in objects]
    any_tex = any(m.has_texture for m in meshes)
    verts, faces, off = [], [], 0
    for m in meshes:
        verts.append(np.asarray(m.vertices))
        faces.append(np.asarray(m.faces) + off)
        off += m.num_vertices
    if not any_tex:
        cols = None
        if all(m.vertex_colors is not None for m in meshes):
            cols = np.concatenate([np.asarray(m.vertex_colors)[:, :3] for m in meshes])
        return Mesh.create(np.concatenate(verts), np.concatenate(faces), vertex_colors=cols)
    texs = [np.asarray(m.texture, np.float32)[..., :3] if m.has_texture else _patch(m) for m in meshes]
    texs = [np.repeat(t, 3, -1) if t.shape[-1] == 1 else t for t in texs]
    H = max(t.shape[0] for t in texs)
    texs = [_resize(t, H) for t in texs]
    W = sum(t.shape[1] for t in texs)
    uvs, uvf, uoff, col = [], [], 0, 0
    for m, t in zip(meshes, texs):
        w = t.shape[1]
        if m.has_texture:
            uv = np.asarray(m.uvs, np.float64).copy()
            # half-texel inset keeps bilinear lookups inside the object's own tile
            uv[:, 0] = (col + 0.5 + np.clip(uv[:, 0], 0, 1) * (w - 1)) / W
            uvs.append(uv)
            uvf.append(np.asarray(m.uv_faces) + uoff)
            uoff += len(uv)
        else:
            uvs.append(np.array([[(col + w / 2) / W, 0.5]]))
            uvf.append(np.full((m.num_faces, 3), uoff))
            uoff += 1
        col += w
    return Mesh.create(np.concatenate(verts), np.concatenate(faces), uvs=np.concatenate(uvs),
                       uv_faces=np.concatenate(uvf), texture=np.concatenate(texs, 1))
