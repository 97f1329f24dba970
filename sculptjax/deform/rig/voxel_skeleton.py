"""Curve skeleton of a closed mesh by voxel thinning: inside voxels -> 1-voxel-thick curves.

The interior is the set of voxel centres inside the mesh. For a closed, consistently oriented
mesh (after welding equal positions) that is ray parity: one ray per grid column along each axis
(embree), inside where an odd number of hits precedes the centre, by majority of the three
axes. Otherwise the generalised winding number (Jacobson et al. 2013, libigl's fast winding
number) > 1/2 at every centre, the sign test of ``sculptjax.extract.voxelize`` in its
``winding_number`` mode: it tolerates holes but costs about 20x more.

Enclosed cavities are filled (a hollow pocket inside a reconstruction would make thinning wrap
a shell around it). The interior is thinned with ``skimage.morphology.skeletonize`` (Lee et
al. 1994, a topology-preserving 3-D thinning) to curves one voxel wide; the Euclidean distance
transform of the interior gives each skeleton voxel its radius (distance to the nearest outside
voxel centre).

Notation: R voxels along the mesh's longest side, h the voxel side (cubic voxels), N skeleton
voxels. Voxel (i, j, k) has its centre at ``origin + h * (i, j, k)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from jaxtyping import Bool, Float, Int
from scipy import ndimage

from sculptjax.errors import InputError
from sculptjax.geometry.adjacency import is_edge_manifold_closed

__all__ = ["VoxelInterior", "winding_numbers", "voxel_interior", "skeleton_voxels"]


@dataclass(frozen=True)
class VoxelInterior:
    """The voxelized inside of a mesh.

    Fields:
        inside: (X, Y, Z) bool, True where the voxel centre is inside the mesh.
        distance: (X, Y, Z) float, distance (world units) from each inside centre to the nearest
            outside centre; 0 outside.
        origin: (3,) world position of voxel (0, 0, 0)'s centre.
        spacing: h, the voxel side in world units.
    """

    inside: Bool[np.ndarray, "X Y Z"]
    distance: Float[np.ndarray, "X Y Z"]
    origin: Float[np.ndarray, "3"]
    spacing: float

    def centres(self, ijk: Int[np.ndarray, "N 3"]) -> Float[np.ndarray, "N 3"]:
        """World positions of voxel centres (N, 3)."""
        return self.origin + self.spacing * np.asarray(ijk, np.float64)

    def centroid(self) -> Float[np.ndarray, "3"]:
        """Volume centroid of the inside voxels (3,)."""
        return self.centres(np.argwhere(self.inside)).mean(0)


def winding_numbers(vertices: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"],
                    points: Float[np.ndarray, "N 3"]) -> Float[np.ndarray, "N"]:
    """Generalised winding numbers (N,) of points w.r.t. a triangle mesh (1 inside, 0 outside)."""
    import igl

    return igl.fast_winding_number(np.ascontiguousarray(vertices, np.float64),
                                   np.ascontiguousarray(faces, np.int64),
                                   np.ascontiguousarray(np.reshape(points, (-1, 3)), np.float64))


def _inside_by_ray_parity(vertices, faces, origin, h, shape) -> np.ndarray:
    """Inside test of every voxel centre by ray parity along x, y and z, majority of the three.

    One ray per grid column and axis (embree through trimesh, all hits); a centre is inside
    along an axis when an odd number of hits lies before it. Exact for a closed mesh; the vote
    outvotes a column that slips through a small hole or grazes an edge.
    """
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    votes = np.zeros(shape, np.int8)
    for ax in range(3):
        o = [k for k in range(3) if k != ax]
        gi, gj = (g.ravel() for g in np.meshgrid(np.arange(shape[o[0]]), np.arange(shape[o[1]]),
                                                 indexing="ij"))
        org = np.zeros((gi.size, 3))
        org[:, o[0]] = origin[o[0]] + h * gi
        org[:, o[1]] = origin[o[1]] + h * gj
        org[:, ax] = origin[ax] - h
        direction = np.zeros((gi.size, 3))
        direction[:, ax] = 1.0
        locs, ray, _ = mesh.ray.intersects_location(org, direction, multiple_hits=True)
        # a hit at t (voxel units) lies before the centres k >= ceil(t)
        first = np.ceil((locs[:, ax] - origin[ax]) / h).astype(np.int64)
        ok = (first >= 0) & (first < shape[ax])
        count = np.zeros((gi.size, shape[ax]), np.int16)
        np.add.at(count, (ray[ok], first[ok]), 1)
        odd = (np.cumsum(count, axis=1) % 2).astype(np.int8)
        votes += np.moveaxis(odd.reshape(shape[o[0]], shape[o[1]], shape[ax]), 2, ax)
    return votes >= 2


def voxel_interior(vertices: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"],
                   resolution: int = 96, *, inside_test: str = "auto") -> VoxelInterior:
    """Voxelize the inside of a mesh on cubic voxels, ``resolution`` along its longest side.

    Two empty voxels pad every side, so thinning never touches the grid border. ``inside_test``:
    "parity" (closed meshes), "winding_number" (tolerates holes) or "auto" (parity when the
    welded mesh is closed and oriented, else the winding number).
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    if f.size == 0:
        raise InputError("cannot rig a mesh without faces: the curve skeleton needs a closed surface")
    if int(resolution) < 16:
        raise InputError(f"voxel_resolution must be at least 16, got {resolution}")
    lo, hi = v.min(0), v.max(0)
    extent = float((hi - lo).max())
    if not extent > 0:
        raise InputError("cannot rig a mesh whose vertices all coincide")
    h = extent / (int(resolution) - 1)
    origin = lo - 2.0 * h
    shape = tuple(int(np.ceil((hi[k] - lo[k]) / h)) + 5 for k in range(3))
    if inside_test not in ("auto", "parity", "winding_number"):
        raise InputError(f"inside_test must be 'auto', 'parity' or 'winding_number', got {inside_test!r}")
    if inside_test == "auto":
        _, weld = np.unique(v, axis=0, return_inverse=True)
        closed = is_edge_manifold_closed(weld.reshape(-1)[f])
        inside_test = "parity" if closed else "winding_number"
    if inside_test == "winding_number":
        axes = [origin[k] + h * np.arange(shape[k]) for k in range(3)]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        inside = (winding_numbers(v, f, pts) > 0.5).reshape(shape)
    else:
        inside = _inside_by_ray_parity(v, f, origin, h, shape)
    # a cavity (a reconstruction's hollow pocket) would wrap the skeleton around itself
    inside = ndimage.binary_fill_holes(inside)
    inside[:2] = inside[-2:] = False
    inside[:, :2] = inside[:, -2:] = False
    inside[:, :, :2] = inside[:, :, -2:] = False
    if inside.sum() < 8:
        raise InputError(f"the mesh encloses {int(inside.sum())} voxels at voxel_resolution {resolution}: "
                         "it is open or too thin to have an inside; close its holes (trimesh fill_holes) "
                         "or raise voxel_resolution")
    distance = ndimage.distance_transform_edt(inside) * h
    return VoxelInterior(inside, distance, origin, h)


def skeleton_voxels(interior: VoxelInterior) -> Int[np.ndarray, "N 3"]:
    """Voxel indices (N, 3) of the thinned interior's largest 26-connected component."""
    from skimage.morphology import skeletonize

    skel = skeletonize(interior.inside) > 0
    labels, n = ndimage.label(skel, structure=np.ones((3, 3, 3), bool))
    if n == 0:
        # a blob thinner than the thinning's own kernel: its deepest voxel stands for it
        return np.argwhere(interior.distance == interior.distance.max())[:1]
    sizes = np.bincount(labels.ravel())[1:]
    return np.argwhere(labels == 1 + int(np.argmax(sizes)))
