"""Automatic skinning weights by bone heat diffusion (Baran & Popović 2007, "Pinocchio", §4).

Notation: V vertices, J joints, L the cotangent Laplacian (libigl signs, ``geometry``), M the
Voronoi mass matrix (diagonal), d_i the distance from vertex i to the nearest bone segment that is
*visible* from it (the straight segment to the closest bone point does not cross the surface),
H_ii = c / d_i² (0 when no bone is visible), p_ij = 1 if joint j owns that nearest bone. Weights
solve, per joint, the heat equilibrium of eq. (1) of the paper with Δ = M⁻¹L:

    (-L + M H) w_j = M H p_j

one sparse SPD factorisation (SuperLU) for all joints. Because L·1 = 0 and Σ_j p_j = 1, the
exact solution already sums to one; we then clip tiny negatives (obtuse cotangents), drop weights
below ``threshold`` (locality) and renormalise.

Bones: joint j owns the segments from j to each of its children; a leaf joint owns a segment from
itself along its parent direction (half the parent bone's length), so rotating a joint moves the
limb below it.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla
import trimesh

from sculptjax.core.mesh import validate_faces
from sculptjax.core.skeleton import Skeleton
from sculptjax.errors import InputError, NumericalError
from sculptjax.geometry.cotangent_laplacian import cotangent_laplacian_scipy
from sculptjax.geometry.mass_matrix import voronoi_mass_numpy

__all__ = ["bone_segments", "bone_heat_weights", "bbw_weights_igl"]


def bone_segments(skeleton: Skeleton):
    """(segments (S, 2, 3), owner (S,) joint index) of the skeleton's bones (see module docstring)."""
    pos = np.asarray(skeleton.positions, np.float64)
    parents = skeleton.parents
    segs, owner = [], []
    children = {j: [c for c, p in enumerate(parents) if p == j] for j in range(len(parents))}
    for j in range(len(parents)):
        if children[j]:
            for c in children[j]:
                segs.append((pos[j], pos[c]))
                owner.append(j)
        elif parents[j] >= 0:
            d = pos[j] - pos[parents[j]]
            segs.append((pos[j], pos[j] + 0.5 * d))
            owner.append(j)
        else:  # a lone root: a point bone
            segs.append((pos[j], pos[j]))
            owner.append(j)
    return np.asarray(segs), np.asarray(owner, np.int64)


def _closest_on_segments(P, segs):
    """Closest points (V, S, 3) and distances (V, S) from points P (V, 3) to segments (S, 2, 3)."""
    a, b = segs[:, 0], segs[:, 1]
    ab = b - a
    denom = np.maximum(np.sum(ab * ab, -1), 1e-30)
    t = np.clip(np.einsum("vsk,sk->vs", P[:, None, :] - a[None], ab) / denom, 0.0, 1.0)
    q = a[None] + t[..., None] * ab[None]
    return q, np.linalg.norm(P[:, None, :] - q, axis=-1)


def bone_heat_weights(vertices, faces, skeleton: Skeleton, *, heat: float = 1.0,
                      threshold: float = 1e-2, visibility: bool = True) -> np.ndarray:
    """Skinning weights (V, J), non-negative, rows summing to one, by bone heat diffusion.

    vertices (V, 3), faces (F, 3) a closed or open triangle mesh; ``heat`` the constant c of
    H = c / d²; ``threshold`` drops smaller weights; ``visibility`` tests bone visibility with ray
    casts (embree via trimesh) as in the paper. Host (numpy/scipy) computation.
    """
    V = np.asarray(vertices, np.float64)
    if V.ndim != 2 or V.shape[1] != 3 or not np.all(np.isfinite(V)):
        raise InputError(f"vertices must be a finite (V, 3) array, got shape {V.shape}")
    F = validate_faces(faces, V.shape[0]).astype(np.int64)
    segs, owner = bone_segments(skeleton)
    J = skeleton.num_joints
    q, dist = _closest_on_segments(V, segs)  # V S
    if visibility:
        mesh = trimesh.Trimesh(V, F, process=False)
        nv, ns = dist.shape
        scale = float(np.linalg.norm(V.max(0) - V.min(0)))
        normals = np.asarray(mesh.vertex_normals)
        origin = V - 1e-4 * scale * normals  # start just inside the surface
        org = np.repeat(origin, ns, axis=0)
        tgt = q.reshape(-1, 3)
        direc = tgt - org
        length = np.linalg.norm(direc, axis=-1)
        ok = length > 1e-12
        direc[ok] /= length[ok, None]
        visible = np.ones(nv * ns, bool)
        idx = np.nonzero(ok)[0]
        if idx.size:
            try:
                from trimesh.ray.ray_pyembree import RayMeshIntersector as _Embree
            except ImportError:
                _Embree = ()
            if not _Embree or not isinstance(mesh.ray, _Embree):
                # trimesh's numpy fallback needs tens of GiB for V x J rays: refuse instead.
                raise InputError("bone-heat visibility needs embree ray casts: pip install embreex "
                                 "(a sculptjax dependency), or pass visibility=False")
            locs, ray_id, _ = mesh.ray.intersects_location(org[idx], direc[idx], multiple_hits=False)
            if len(ray_id):
                hit_d = np.linalg.norm(locs - org[idx][ray_id], axis=-1)
                blocked = hit_d < length[idx][ray_id] - 1e-6 * scale
                visible[idx[ray_id[blocked]]] = False
        visible = visible.reshape(nv, ns)
        vdist = np.where(visible, dist, np.inf)
    else:
        vdist = dist
    best = np.min(vdist, axis=1)
    has = np.isfinite(best)
    # ties (within 1e-6 relative) split p evenly, so symmetric vertices stay symmetric
    near = has[:, None] & (vdist <= best[:, None] * (1 + 1e-6) + 1e-12)
    P = np.zeros((V.shape[0], J))
    for s in range(len(segs)):
        P[:, owner[s]] += near[:, s]
    rs = P.sum(1, keepdims=True)
    P = np.where(rs > 0, P / np.where(rs > 0, rs, 1.0), 0.0)
    H = np.where(has, heat / np.maximum(best, 1e-8) ** 2, 0.0)
    L = cotangent_laplacian_scipy(V, F)
    M = voronoi_mass_numpy(V, F)
    A = (-L + sp.diags(M * H)).tocsc()
    try:
        lu = sla.splu(A, permc_spec="COLAMD")
    except RuntimeError as e:
        raise NumericalError(f"bone heat system is singular ({e}): a part of the mesh sees no bone; "
                             "check that the skeleton lies inside the mesh") from None
    W = lu.solve((M * H)[:, None] * P)
    if not np.all(np.isfinite(W)):
        raise NumericalError("bone heat weights are not finite; is the mesh degenerate?")
    W = np.clip(W, 0.0, None)
    W[W < threshold] = 0.0
    s = W.sum(1, keepdims=True)
    if np.any(s <= 0):
        # a vertex every weight dropped out of: give it to its nearest bone owner
        i = np.nonzero(s[:, 0] <= 0)[0]
        W[i, owner[np.argmin(dist[i], axis=1)]] = 1.0
        s = W.sum(1, keepdims=True)
    return (W / s).astype(np.float32)


def bbw_weights_igl(vertices, faces, skeleton: Skeleton, *, ring: float = 1.25, max_iter: int = 100) -> np.ndarray:
    """Bounded biharmonic weights (Jacobson et al. 2011) with libigl, as a reference (host, slow).

    Solved on the surface triangle mesh (libigl's ``bbw`` accepts triangles): for each joint, the
    vertices nearest to the bones it owns (within ``ring`` times that joint's smallest distance)
    are constrained to a one-hot weight; the rest are free, bounded in [0, 1], with partition of
    unity. Returns (V, J) weights normalised to sum to one.
    """
    import igl

    V = np.asarray(vertices, np.float64)
    if V.ndim != 2 or V.shape[1] != 3 or not np.all(np.isfinite(V)):
        raise InputError(f"vertices must be a finite (V, 3) array, got shape {V.shape}")
    F = validate_faces(faces, V.shape[0]).astype(np.int64)  # validated: libigl segfaults otherwise
    segs, owner = bone_segments(skeleton)
    _, dist = _closest_on_segments(V, segs)
    J = skeleton.num_joints
    near_seg = np.argmin(dist, axis=1)
    d = dist[np.arange(len(V)), near_seg]
    own = owner[near_seg]
    b, bc = [], []
    for j in range(J):
        mine = np.nonzero(own == j)[0]
        if mine.size == 0:
            continue
        sel = mine[d[mine] <= ring * d[mine].min() + 1e-12]
        b.extend(sel.tolist())
        row = np.zeros(J)
        row[j] = 1.0
        bc.extend([row] * len(sel))
    if not b:
        raise InputError("no vertex is near any bone; is the skeleton inside the mesh?")
    W = igl.bbw(V, F, np.asarray(b, np.int64), np.asarray(bc, np.float64), partition_unity=True,
                max_iter=int(max_iter))
    W = np.clip(np.asarray(W), 0.0, None)
    s = W.sum(1, keepdims=True)
    if np.any(s <= 0) or not np.all(np.isfinite(W)):
        raise NumericalError("libigl bbw returned rows without weight; try a larger ring")
    return (W / s).astype(np.float32)
