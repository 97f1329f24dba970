"""Carving: boolean difference of a textured mesh and a placed mold (manifold3d).

The object is handed to manifold3d with per-corner properties (x, y, z, u, v): vertices that share
a position but not a UV (texture seams) are listed in ``merge_from/merge_to`` so the solid stays
watertight, and manifold3d interpolates the UVs of the object's faces where the cut splits them —
kept faces keep their texture exactly. Faces that come from the mold (the cut walls) get, at each
corner, the UV of the nearest point of the original surface (trimesh proximity), so they show the
texture of the surface they were carved from; a wall triangle whose corners land in different UV
charts takes the UV of its centroid's nearest point instead (no smearing across the atlas).
"""

from __future__ import annotations

import manifold3d as m3d
import numpy as np
import trimesh

from sculptjax.core.mesh import Mesh
from sculptjax.errors import InputError
from sculptjax.geometry.adjacency import boundary_edges, is_edge_manifold_closed

__all__ = ["carve", "mold_mesh", "MOLDS", "to_manifold"]

MOLDS = ("star", "sphere", "cube", "cylinder")
_MARK = -7.0  # u, v of mold corners before texturing


def _weld(vertices: np.ndarray, faces: np.ndarray):
    """Merge exactly coincident positions (meshes loaded from OBJ split vertices at UV seams)."""
    uniq, inv = np.unique(np.round(vertices, 7), axis=0, return_inverse=True)
    first = np.zeros(len(uniq), np.int64)
    first[inv[::-1]] = np.arange(len(vertices))[::-1]
    return vertices[first], inv.reshape(-1)[faces]


def _not_watertight(faces, what: str) -> InputError:
    nb = len(boundary_edges(faces))
    return InputError(
        f"{what} is not watertight ({nb} boundary edges, or non-manifold / inconsistently oriented "
        "edges), so a boolean difference is undefined. Repair it first: e.g. "
        "trimesh.repair.fill_holes(m) and trimesh.repair.fix_normals(m), or re-extract the mesh from "
        "the field (sculptjax extract gives closed isosurfaces), then carve again")


def to_manifold(mesh: Mesh, what: str = "the mesh"):
    """manifold3d solid of a Mesh with (x, y, z, u, v) properties; InputError if not watertight."""
    V = np.asarray(mesh.vertices, np.float64)
    F = np.asarray(mesh.faces, np.int64)
    Vw, Fw = _weld(V, F)
    if not is_edge_manifold_closed(Fw):
        raise _not_watertight(Fw, what)
    if mesh.uvs is not None:
        UV = np.asarray(mesh.uvs, np.float64)
        TF = np.asarray(mesh.uv_faces, np.int64)
    else:
        UV, TF = np.zeros((1, 2)), np.zeros_like(Fw)
    pairs = np.stack([Fw.reshape(-1), TF.reshape(-1)], 1)
    uniq, inv = np.unique(pairs, axis=0, return_inverse=True)
    props = np.concatenate([Vw[uniq[:, 0]], UV[uniq[:, 1]]], 1).astype(np.float32)
    tri = inv.reshape(-1, 3).astype(np.uint32)
    # merge vectors: every property vertex onto the first one with the same position
    rep = {}
    mf, mt = [], []
    for k, v in enumerate(uniq[:, 0]):
        if v in rep:
            mf.append(k)
            mt.append(rep[v])
        else:
            rep[v] = k
    mm = m3d.Mesh(vert_properties=np.ascontiguousarray(props), tri_verts=np.ascontiguousarray(tri), merge_from_vert=np.asarray(mf, np.uint32),
                  merge_to_vert=np.asarray(mt, np.uint32))
    solid = m3d.Manifold(mm)
    if solid.status() != m3d.Error.NoError:
        raise _not_watertight(Fw, what)
    return solid


def _star(points=5, r_out=1.0, r_in=0.45):
    a = np.pi / 2 + np.arange(2 * points) * np.pi / points
    r = np.where(np.arange(2 * points) % 2 == 0, r_out, r_in)
    return np.stack([r * np.cos(a), r * np.sin(a)], 1)


def mold_mesh(kind: str, size: float = 0.2, depth: float = 0.5, transform=None):
    """A mold solid (manifold3d) of half-width ``size`` centred at the origin, then ``transform``.

    ``star``, ``cylinder``: prisms along z of length ``depth``; ``sphere``; ``cube``. Its corners
    carry (u, v) = marker properties so the carve can tell cut walls from kept faces.
    """
    if size <= 0 or depth <= 0:
        raise InputError(f"mold size and depth must be positive, got size={size}, depth={depth}")
    if kind == "star":
        solid = m3d.Manifold.extrude(m3d.CrossSection([_star() * size]), depth).translate((0, 0, -depth / 2))
    elif kind == "cylinder":
        solid = m3d.Manifold.cylinder(depth, size, size, 48).translate((0, 0, -depth / 2))
    elif kind == "sphere":
        solid = m3d.Manifold.sphere(size, 48)
    elif kind == "cube":
        solid = m3d.Manifold.cube((2 * size, 2 * size, 2 * size), True)
    else:
        raise InputError(f"unknown mold {kind!r}; use one of {MOLDS} or a mesh file")
    return _with_marker(solid, transform)


def _with_marker(solid, transform):
    mesh = solid.to_mesh()
    p = np.asarray(mesh.vert_properties)[:, :3]
    if transform is not None:
        T = np.asarray(transform, np.float64)
        p = p @ T[:3, :3].T + T[:3, 3]
    props = np.concatenate([p, np.full((len(p), 2), _MARK)], 1).astype(np.float32)
    return m3d.Manifold(m3d.Mesh(vert_properties=np.ascontiguousarray(props),
                                 tri_verts=np.array(mesh.tri_verts, np.uint32, copy=True)))


def carve(mesh: Mesh, mold, transform=None) -> Mesh:
    """Boolean difference ``mesh - mold``; ``mold`` is a Mesh or a manifold3d solid from ``mold_mesh``.

    Returns a watertight Mesh; kept faces keep their UVs (interpolated where cut), wall faces get
    UVs of the nearest original surface point; the texture is unchanged.
    """
    solid = to_manifold(mesh, "the mesh to carve")
    if isinstance(mold, Mesh):
        mold = _with_marker(to_manifold(mold.replace(uvs=None, uv_faces=None), "the mold"), transform)
    elif transform is not None:
        raise InputError("pass the transform to mold_mesh(...) for a built-in mold")
    out = (solid - mold).to_mesh()
    props = np.asarray(out.vert_properties, np.float64)
    tri = np.asarray(out.tri_verts, np.int64)
    if len(tri) == 0:
        raise InputError("the mold removes the whole object; make it smaller or move it")
    # weld property vertices back to positions
    pos_index = np.arange(len(props))
    mf, mt = np.asarray(out.merge_from_vert, np.int64), np.asarray(out.merge_to_vert, np.int64)
    pos_index[mf] = mt
    uniq, pos_of = np.unique(pos_index, return_inverse=True)
    verts = props[uniq, :3]
    faces = pos_of[tri]
    uv = props[:, 3:5].copy()
    if mesh.uvs is not None:
        wall = np.any(uv[tri] < _MARK / 2, axis=(1, 2))
        if wall.any():
            src = trimesh.Trimesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces), process=False)
            corner_uv = np.asarray(mesh.uvs, np.float64)[np.asarray(mesh.uv_faces)]  # F 3 2
            wt = tri[wall]
            pts = props[wt.reshape(-1), :3]
            cp, _, fid = trimesh.proximity.closest_point(src, pts)
            bc = trimesh.triangles.points_to_barycentric(src.triangles[fid], cp)
            uvw = np.einsum("nk,nkc->nc", bc, corner_uv[fid]).reshape(-1, 3, 2)
            cen = props[wt, :3].mean(1)
            cpc, _, fidc = trimesh.proximity.closest_point(src, cen)
            bcc = trimesh.triangles.points_to_barycentric(src.triangles[fidc], cpc)
            uvc = np.einsum("nk,nkc->nc", bcc, corner_uv[fidc])
            spread = np.ptp(uvw, axis=1).max(-1)
            uvw = np.where((spread > 0.05)[:, None, None], uvc[:, None, :], uvw)
            # wall corners get their own uv entries
            base = len(uv)
            uv = np.concatenate([uv, uvw.reshape(-1, 2)])
            tri = tri.copy()
            tri[wall] = base + np.arange(3 * len(wt)).reshape(-1, 3)
        return Mesh.create(verts, faces, uvs=np.clip(uv, 0.0, 1.0), uv_faces=tri, texture=mesh.texture,
                           vertex_colors=None)
    return Mesh.create(verts, faces)
