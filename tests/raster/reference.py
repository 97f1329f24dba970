"""Independent reference for the rasterizer: embree ray casting through trimesh, plus the
"within one pixel of a triangle edge" test used to exclude ambiguous pixels (numpy only)."""

from __future__ import annotations

import numpy as np
import trimesh
from trimesh.ray.ray_pyembree import RayMeshIntersector


def camera_frame(cam):
    c2w = np.asarray(cam.camera_to_world, np.float64)
    return c2w[:3, 3], -c2w[:3, 2]  # centre, forward (view looks down -z)


def raycast(vertices, faces, cam):
    """(H, W) triangle id (-1 none) and camera-space depth (0 none), rays starting at the near plane."""
    h, w = cam.height, cam.width
    centre, fwd = camera_frame(cam)
    fx, fy, cx, cy = (float(getattr(cam, k)) for k in ("fx", "fy", "cx", "cy"))
    j, i = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    d = np.stack([(j - cx) / fx, -(i - cy) / fy, -np.ones_like(j)], -1).reshape(-1, 3)
    dirs = d @ np.asarray(cam.camera_to_world, np.float64)[:3, :3].T
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    near = float(cam.near)
    org = centre[None] + dirs * (near / (dirs @ fwd))[:, None]
    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces), process=False)
    loc, ri, ti = RayMeshIntersector(mesh).intersects_location(org, dirs, multiple_hits=False)
    tid = np.full(h * w, -1, np.int64)
    depth = np.zeros(h * w)
    tid[ri] = ti
    depth[ri] = (loc - centre[None]) @ fwd
    return tid.reshape(h, w), depth.reshape(h, w)


def _clip_polygons(vertices, faces, tris, cam):
    """Screen polygons (N, 4, 2) of triangles ``tris`` clipped to the near plane, and counts (N,)."""
    m = np.asarray(cam.world_to_camera, np.float64)
    fx, fy, cx, cy = (float(getattr(cam, k)) for k in ("fx", "fy", "cx", "cy"))
    near = float(cam.near)
    pv = np.asarray(vertices, np.float64)[np.asarray(faces)[tris]] @ m[:3, :3].T + m[:3, 3]  # (N, 3, 3)
    n = len(tris)
    poly = np.zeros((n, 4, 3))
    count = np.zeros(n, np.int64)
    d = -pv[..., 2]
    front = np.all(d >= near, axis=1)
    poly[front, :3] = pv[front]
    count[front] = 3
    for k in np.nonzero(~front)[0]:  # few: Sutherland-Hodgman against the near plane
        out = []
        for i in range(3):
            a, b = pv[k, i], pv[k, (i + 1) % 3]
            da, db = -a[2], -b[2]
            if da >= near:
                out.append(a)
            if (da >= near) != (db >= near):
                t = (near - da) / (db - da)
                out.append(a + t * (b - a))
        for i, p in enumerate(out[:4]):
            poly[k, i] = p
        count[k] = len(out[:4])
    dd = np.where(count[:, None] > 0, -poly[..., 2], 1.0)
    dd = np.where(dd > 0, dd, 1.0)
    px = np.stack([cx + fx * poly[..., 0] / dd, cy - fy * poly[..., 1] / dd], -1)
    return px, count


def near_edge(vertices, faces, tri_id, cam, radius=1.0):
    """(H, W) bool: pixel centre within ``radius`` pixels of an edge of its triangle in tri_id."""
    h, w = tri_id.shape
    flat = tri_id.reshape(-1)
    out = np.zeros(h * w, bool)
    sel = np.nonzero(flat >= 0)[0]
    if sel.size == 0:
        return out.reshape(h, w)
    uniq, inv = np.unique(flat[sel], return_inverse=True)
    px, count = _clip_polygons(vertices, faces, uniq, cam)
    poly, cnt = px[inv], count[inv]
    jj, ii = sel % w, sel // w
    p = np.stack([jj + 0.5, ii + 0.5], -1)
    dmin = np.full(sel.size, np.inf)
    for e in range(4):
        a = poly[:, e]
        b = poly[:, (e + 1) % 4]
        b = np.where(((e + 1) % 4 < cnt)[:, None], b, poly[:, 0])  # close the polygon
        ab = b - a
        t = np.clip(np.sum((p - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-30), 0, 1)
        dist = np.linalg.norm(p - (a + t[:, None] * ab), axis=-1)
        dmin = np.where(e < cnt, np.minimum(dmin, dist), dmin)
    out[sel] = dmin < radius
    return out.reshape(h, w)


def compare(vertices, faces, cam, tri_ours, depth_ours):
    """Agreement statistics of our ids/depth with the embree reference on unambiguous pixels."""
    tri_ref, depth_ref = raycast(vertices, faces, cam)
    excused = near_edge(vertices, faces, tri_ref, cam) | near_edge(vertices, faces, tri_ours, cam)
    keep = ~excused
    agree = (tri_ref == tri_ours) & keep
    both = agree & (tri_ref >= 0)
    rel = np.abs(depth_ours[both] - depth_ref[both]) / depth_ref[both]
    return {
        "kept": int(keep.sum()),
        "kept_hits": int((keep & (tri_ref >= 0)).sum()),
        "id_agreement": float(agree.sum() / max(keep.sum(), 1)),
        "max_rel_depth": float(rel.max()) if rel.size else 0.0,
    }
