"""Meshes through trimesh: OBJ(+MTL+texture), GLB/GLTF, PLY, STL into ``Mesh`` and back.

trimesh stores one UV per vertex; ``Mesh`` stores per-corner UVs with their own face indices.
Loading keeps trimesh's vertex split at UV seams (``uv_faces == faces``); saving splits vertices
at every distinct (vertex, uv) corner pair, so the corner positions and corner UVs round-trip.
UVs follow trimesh/OBJ (v = 0 at the bottom of the texture image).
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from sculptjax.core.mesh import Mesh, validate_faces
from sculptjax.errors import InputError
from sculptjax.io.atomic import atomic_path
from sculptjax.io.images import to_uint8

__all__ = ["load_mesh", "save_mesh", "mesh_to_trimesh", "trimesh_to_mesh"]

_FORMATS = {".obj": "obj", ".glb": "glb", ".gltf": "gltf", ".ply": "ply", ".stl": "stl", ".off": "off"}


def _texture_of(visual):
    mat = getattr(visual, "material", None)
    if mat is None:
        return None
    img = getattr(mat, "baseColorTexture", None)
    if img is None:
        img = getattr(mat, "image", None)
    if img is None:
        return None
    arr = np.asarray(img.convert("RGBA") if img.mode in ("P", "LA", "L") else img, np.float32) / 255.0
    if arr.ndim == 2:
        arr = arr[..., None]
    if arr.shape[-1] == 4 and np.all(arr[..., 3] >= 1.0):
        arr = arr[..., :3]
    return arr


# coordinates beyond this lose every product (areas, normals, the rasterizer's edge functions) to
# overflow in float32, long before the cast itself does (3.4e38)
_FLOAT32_LIMIT = 1e18


def _weld(verts: np.ndarray, faces: np.ndarray):
    """Merge vertices at exactly the same position (file formats split them at UV seams)."""
    uniq, inverse = np.unique(verts, axis=0, return_inverse=True)
    return uniq, inverse.reshape(-1)[faces]


def trimesh_to_mesh(tm: trimesh.Trimesh, source: str = "mesh", weld: bool = True) -> Mesh:
    """Convert a trimesh.Trimesh (with TextureVisuals or vertex colours) to a validated Mesh.

    With ``weld`` (default) vertices that a file split at UV seams are merged again (their UVs
    stay per corner), so the surface is connected for Laplacians, skinning weights and ARAP.
    Vertex-coloured meshes are not welded (colours are per vertex).
    """
    verts = np.asarray(tm.vertices, np.float64)
    big = np.abs(np.where(np.isfinite(verts), verts, 0.0)).max(initial=0.0)
    if big > _FLOAT32_LIMIT:  # the float32 cast would give inf (and a zero-area or NaN surface)
        raise InputError(f"{source}: vertex coordinates reach {big:.3g}, too large for float32 arithmetic "
                         f"(areas and lengths overflow above |x| = {_FLOAT32_LIMIT:.0e}): rescale the mesh, "
                         "e.g. to unit size")
    faces = validate_faces(np.asarray(tm.faces), len(verts), name=f"faces of {source}")
    uvs = uv_faces = tex = vc = None
    vis = tm.visual
    if isinstance(vis, trimesh.visual.TextureVisuals) and vis.uv is not None and len(vis.uv) == len(verts):
        uvs, uv_faces = np.asarray(vis.uv, np.float32), faces
        tex = _texture_of(vis)
    elif vis is not None and getattr(vis, "kind", None) == "vertex":
        vc = np.asarray(vis.vertex_colors, np.float32)[:, :4] / 255.0
    if weld and vc is None and np.all(np.isfinite(verts)):
        verts, faces = _weld(verts, faces)
    try:
        return Mesh.create(verts, faces, uvs=uvs, uv_faces=uv_faces, texture=tex, vertex_colors=vc)
    except InputError as e:
        raise InputError(f"{source}: {e}") from None


def load_mesh(path) -> Mesh:
    """Read a mesh file into a Mesh (a multi-object scene is merged with its transforms applied)."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p} is a folder; give the mesh file (OBJ/GLB/GLTF/PLY)")
    if not p.is_file():
        raise InputError(f"mesh file {p} does not exist")
    if p.suffix.lower() not in _FORMATS:
        raise InputError(f"unsupported mesh format {p.suffix!r} for {p}; use one of {sorted(_FORMATS)}")
    try:
        loaded = trimesh.load(str(p), process=False, maintain_order=True)
    except Exception as e:  # trimesh raises many types on malformed files
        raise InputError(f"cannot read mesh {p}: {type(e).__name__}: {e}") from None
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)]
        if not geoms:
            raise InputError(f"{p} contains no triangle mesh")
        loaded = geoms[0] if len(geoms) == 1 else trimesh.util.concatenate(geoms)
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise InputError(f"{p} contains no triangles")
    if p.suffix.lower() == ".obj":
        _warn_missing_materials(p)
    mesh = trimesh_to_mesh(loaded, source=str(p))
    v = np.asarray(mesh.vertices, np.float64)[np.asarray(mesh.faces)]
    if not np.any(np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=-1) > 0):
        raise InputError(f"{p}: every triangle has zero area (coincident or collinear vertices): "
                         "there is no surface to render or edit")
    return mesh


def _warn_missing_materials(p: Path) -> None:
    """Warn for each ``mtllib`` of an OBJ that does not exist (the mesh then loads untextured)."""
    try:
        fh = open(p, errors="replace")
    except OSError:
        return
    with fh:
        names = []
        for line in fh:  # material libraries come before the faces
            if line.startswith("f "):
                break
            if line.startswith("mtllib"):
                names.append(line[len("mtllib"):].strip())
    for name in names:
        if name and not (p.parent / name).is_file():
            warnings.warn(f"{p}: material library {name!r} (mtllib) is missing; the mesh loads "
                          "without its texture", UserWarning, stacklevel=3)


def mesh_to_trimesh(mesh: Mesh, name: str = "material", with_uvs: bool = True) -> trimesh.Trimesh:
    """Convert a Mesh to trimesh, splitting vertices at distinct (vertex, uv) corners."""
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64)
    if mesh.uvs is None or not with_uvs:
        vis = None
        if mesh.vertex_colors is not None:
            vis = trimesh.visual.ColorVisuals(vertex_colors=to_uint8(np.asarray(mesh.vertex_colors)))
        return trimesh.Trimesh(v, f, visual=vis, process=False)
    uf = np.asarray(mesh.uv_faces, np.int64)
    pairs = np.stack([f.reshape(-1), uf.reshape(-1)], -1)
    uniq, inverse = np.unique(pairs, axis=0, return_inverse=True)
    new_v = v[uniq[:, 0]]
    new_uv = np.asarray(mesh.uvs, np.float64)[uniq[:, 1]]
    new_f = inverse.reshape(-1, 3)
    image = None
    if mesh.texture is not None:
        t = np.asarray(mesh.texture)
        image = Image.fromarray(to_uint8(t[..., 0] if t.shape[-1] == 1 else t))
    material = None
    if image is not None:
        material = trimesh.visual.material.SimpleMaterial(image=image, name=name)
    vis = trimesh.visual.TextureVisuals(uv=new_uv, image=image, material=material)
    return trimesh.Trimesh(new_v, new_f, visual=vis, process=False)


def save_mesh(mesh: Mesh, path) -> Path:
    """Write a Mesh to OBJ (+ MTL + PNG texture beside it), GLB, GLTF, PLY or STL, atomically.

    OBJ and GLB/GLTF keep UVs and texture; PLY, STL and OFF keep geometry and vertex colours.
    """
    p = Path(path)
    fmt = _FORMATS.get(p.suffix.lower())
    if fmt is None:
        raise InputError(f"unsupported mesh format {p.suffix!r} for {p}; use one of {sorted(_FORMATS)}")
    # PLY and STL carry geometry (and vertex colours) only.
    tm = mesh_to_trimesh(mesh, name=p.stem, with_uvs=fmt not in ("ply", "stl", "off"))
    p.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "obj":
        text, files = trimesh.exchange.obj.export_obj(
            tm, include_texture=True, return_texture=True, mtl_name=p.stem + ".mtl")
        for name, data in files.items():
            with atomic_path(p.parent / name) as tmp:
                tmp.write_bytes(data)
        with atomic_path(p) as tmp:
            tmp.write_text(text)
        return p
    if fmt == "gltf":
        files = tm.export(file_type="gltf")
        for name, data in files.items():
            target = p if name.endswith(".gltf") else p.parent / name
            with atomic_path(target) as tmp:
                tmp.write_bytes(data)
        return p
    data = tm.export(file_type=fmt)
    with atomic_path(p) as tmp:
        tmp.write_bytes(data if isinstance(data, bytes) else data.encode())
    return p
