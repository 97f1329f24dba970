"""Curve skeleton of a closed mesh by voxel thinning: inside voxels -> 1-voxel-thick curves.

The interior is the set of voxel centres whose generalised winding number (Jacobson et al. 2013,
libigl's fast winding number) exceeds 1/2, the sign test of ``sculptjax.extract.voxelize`` in its
``winding_number`` mode: a closed mesh gives its exact inside, a mesh with small holes a nearly
exact one. The interior is thinned with ``skimage.morphology.skeletonize`` (Lee et al. 1994, a
topology-preserving 3-D thinning) to curves one voxel wide; the Euclidean distance transform of
the interior gives each skeleton voxel its radius (distance to the nearest outside voxel centre).

Notation: R voxels along the mesh's longest side, h the voxel side (cubic voxels), N skeleton
voxels. Voxel (i, j, k) has its centre at ``origin + h * (i, j, k)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from jaxtyping import Bool, Float, Int
from scipy import ndimage

from sculptjax.errors import InputError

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


def _inside_coarse_to_fine(vertices, faces, origin, h, shape) -> np.ndarray:
    """Inside test on every voxel centre, exact where it matters.

    The winding number is evaluated on every second voxel; a fine voxel whose coarse neighbours
    all agree takes their value, the others (near the surface) are evaluated exactly. Parts
    thinner than two voxels can fall between coarse samples and be missed.
    """
    coarse_shape = tuple((s + 1) // 2 + 1 for s in shape)
    axes = [origin[k] + 2.0 * h * np.arange(coarse_shape[k]) for k in range(3)]
    cpts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    coarse = (winding_numbers(vertices, faces, cpts) > 0.5).reshape(coarse_shape)
    # each fine voxel sits in (or on) the coarse cell [i//2, i//2 + 1] per axis
    idx = np.meshgrid(*[np.arange(s) // 2 for s in shape], indexing="ij")
    lo_all = np.ones(shape, bool)
    hi_any = np.zeros(shape, bool)
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                c = coarse[idx[0] + dx, idx[1] + dy, idx[2] + dz]
                lo_all &= c
                hi_any |= c
    inside = lo_all.copy()
    # one voxel of margin: the surface may cross a fine voxel whose coarse cell looked uniform
    unsure = ndimage.binary_dilation(hi_any & ~lo_all, structure=np.ones((3, 3, 3), bool))
    ijk = np.argwhere(unsure)
    if len(ijk):
        inside[unsure] = winding_numbers(vertices, faces, origin + h * ijk) > 0.5
    return inside


def voxel_interior(vertices: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"],
                   resolution: int = 96, *, exact: bool = False) -> VoxelInterior:
    """Voxelize the inside of a mesh on cubic voxels, ``resolution`` along its longest side.

    Two empty voxels pad every side, so thinning never touches the grid border. ``exact``
    evaluates the winding number at every voxel (else coarse to fine, see
    ``_inside_coarse_to_fine``; parts thinner than two voxels may be missed either way).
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
    if exact:
        axes = [origin[k] + h * np.arange(shape[k]) for k in range(3)]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        inside = (winding_numbers(v, f, pts) > 0.5).reshape(shape)
    else:
        inside = _inside_coarse_to_fine(v, f, origin, h, shape)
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
