"""Field -> triangle mesh: marching cubes, coarse-to-fine bbox, clean-up, orientation, decimation.

Follows threestudio's exporter (``BaseImplicitGeometry.isosurface``): the density grid over the
scene bound, the surface at ``density = threshold`` (a float, default 25, or ``"auto"`` = the mean
of the densities above 1e-5), an optional second pass on the first mesh's bbox grown by 10 %
(``isosurface_coarse_to_fine``), and removal of small components (threestudio's
``isosurface_outlier_n_faces_threshold``: a float is a fraction of all faces, an int a count).
Marching cubes is scikit-image's Lewiner variant on the CPU.

Notation: V vertices, F faces, R grid resolution, level = the density threshold.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Dict, Optional, Tuple, Union

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import csgraph

from sculptjax.core.mesh import Mesh
from sculptjax.errors import InputError
from sculptjax.extract.density_grid import DensityGrid, evaluate_grid
from sculptjax.extract.field import Field, make_bbox

__all__ = [
    "EmptyIsosurfaceError",
    "IsosurfaceOptions",
    "IsosurfaceResult",
    "auto_threshold",
    "marching_cubes",
    "remove_small_components",
    "orient_outward",
    "decimate",
    "extract_isosurface",
]


class EmptyIsosurfaceError(InputError):
    """The chosen threshold lies outside the density range: no surface to extract."""


@dataclasses.dataclass(frozen=True)
class IsosurfaceOptions:
    """Isosurface settings (defaults: threestudio's exporter; the official run uses resolution 128).

    resolution: grid points per axis (128 official run, 256 in the paper).
    threshold: density level (float) or "auto" (mean of densities > 1e-5, threestudio).
    coarse_to_fine: run a second pass on the first mesh's bbox grown by ``margin``.
    margin: fraction of the first mesh's extent added on each side for the second pass.
    min_component_faces: components with fewer faces are removed; a float in (0, 1) is a fraction
        of all faces, an int a face count, 0 keeps everything. The largest component always stays.
    face_budget: decimate to at most this many faces (quadric, fast-simplification); None = off.
    chunk_size: points per jit call when sampling the grid.
    """

    resolution: int = 128
    threshold: Union[float, int, str] = 25.0
    coarse_to_fine: bool = True
    margin: float = 0.1
    min_component_faces: Union[int, float] = 0.01
    face_budget: Optional[int] = None
    chunk_size: int = 1 << 18


@dataclasses.dataclass(frozen=True)
class IsosurfaceResult:
    """What ``extract_isosurface`` returns: the mesh and how it was obtained.

    mesh: Mesh, faces counter-clockwise seen from outside.
    level: the density threshold used.
    bbox: (2, 3) the bbox of the final pass.
    density_range: (min, max) density over the final grid.
    timings: seconds per stage ('grid', 'marching_cubes', 'cleanup', 'decimate', ...).
    """

    mesh: Mesh
    level: float
    bbox: np.ndarray
    density_range: Tuple[float, float]
    timings: Dict[str, float]


def auto_threshold(density: np.ndarray, eps: float = 1e-5) -> float:
    """threestudio's automatic level: the mean of the densities above ``eps``."""
    d = np.asarray(density)
    pos = d[d > eps]
    if pos.size == 0:
        raise EmptyIsosurfaceError(
            f"cannot choose an automatic threshold: no density above {eps} on the grid "
            f"(range {float(d.min()):.4g} to {float(d.max()):.4g}); the field is empty in its bbox"
        )
    return float(pos.mean())


def _empty_message(level, dmin, dmax, where):
    lo, hi = float(dmin), float(dmax)
    suggest = 0.5 * (lo + hi)
    return (f"isosurface at threshold {level:.4g} is empty: the density on {where} ranges from "
            f"{lo:.4g} to {hi:.4g}; choose a threshold inside that range, e.g. threshold={suggest:.4g}, "
            f"or threshold='auto'")


def marching_cubes(grid: DensityGrid, level: float) -> Tuple[np.ndarray, np.ndarray]:
    """Surface ``density = level`` of a grid -> (V, 3) float32 world vertices, (F, 3) int32 faces.

    Faces are counter-clockwise seen from the low-density side (outside). Raises
    EmptyIsosurfaceError, with the density range and a suggested threshold, when the level
    lies outside the grid's values.
    """
    from skimage import measure

    d = grid.density
    dmin, dmax = float(d.min()), float(d.max())
    if not dmin < level < dmax:
        raise EmptyIsosurfaceError(_empty_message(level, dmin, dmax, f"the {d.shape[0]}x{d.shape[1]}x"
                                                  f"{d.shape[2]} grid over {np.round(grid.bbox, 4).tolist()}"))
    verts, faces, _, _ = measure.marching_cubes(d, level=float(level), spacing=tuple(float(s) for s in grid.spacing),
                                                allow_degenerate=False)
    verts = verts.astype(np.float64) + grid.bbox[0].astype(np.float64)
    # skimage's winding is clockwise seen from the low side for an inside-high field; flip it.
    faces = faces[:, ::-1]
    return verts.astype(np.float32), np.ascontiguousarray(faces, dtype=np.int32)


def _components(num_vertices: int, faces: np.ndarray) -> Tuple[int, np.ndarray]:
    """Connected components of the vertex graph -> (count, (F,) component of each face)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], 0)
    adj = sparse.coo_matrix((np.ones(len(e), np.int8), (e[:, 0], e[:, 1])), shape=(num_vertices,) * 2)
    n, labels = csgraph.connected_components(adj, directed=False)
    return n, labels[faces[:, 0]]


def _compact(verts: np.ndarray, faces: np.ndarray):
    used = np.unique(faces)
    remap = np.full(len(verts), -1, np.int64)
    remap[used] = np.arange(len(used))
    return verts[used], remap[faces].astype(np.int32)


def remove_small_components(verts, faces, min_faces: Union[int, float] = 0.01):
    """Drop connected components with fewer than ``min_faces`` faces (a float: fraction of F).

    The largest component is always kept. Returns compacted (vertices, faces).
    """
    faces = np.asarray(faces)
    if len(faces) == 0:
        return np.asarray(verts), faces
    if isinstance(min_faces, float) and not 0.0 <= min_faces < 1.0:
        raise InputError(f"min_component_faces as a fraction must be in [0, 1), got {min_faces}")
    thresh = min_faces * len(faces) if isinstance(min_faces, float) else int(min_faces)
    n, comp = _components(len(verts), faces)
    counts = np.bincount(comp, minlength=n)
    keep = counts >= thresh
    keep[np.argmax(counts)] = True
    return _compact(np.asarray(verts), faces[keep[comp]])


def orient_outward(verts, faces, grid: DensityGrid):
    """Make every component's faces counter-clockwise seen from outside.

    For each connected component, the density is sampled half a voxel in front of and behind
    each face along its normal (trilinear on the grid); outward normals point toward lower
    density. A component whose area-weighted vote says inward is flipped. Works for open
    components too (a surface cut by the bbox), where a signed volume would not.
    """
    verts = np.asarray(verts, np.float64)
    faces = np.asarray(faces).copy()
    if len(faces) == 0:
        return verts.astype(np.float32), faces
    tri = verts[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(cross, axis=1)
    normal = cross / np.maximum(area2, 1e-30)[:, None]
    centre = tri.mean(1)
    h = 0.5 * float(np.min(grid.spacing))
    to_idx = lambda p: ((p - grid.bbox[0]) / grid.spacing).T
    d_out = ndimage.map_coordinates(grid.density, to_idx(centre + h * normal), order=1, mode="nearest")
    d_in = ndimage.map_coordinates(grid.density, to_idx(centre - h * normal), order=1, mode="nearest")
    vote = np.sign(d_in - d_out) * area2
    n, comp = _components(len(verts), faces)
    score = np.bincount(comp, weights=vote, minlength=n)
    flip = score[comp] < 0
    faces[flip] = faces[flip][:, ::-1]
    return verts.astype(np.float32), faces


def decimate(verts, faces, face_budget: int, aggressiveness: int = 7):
    """Quadric decimation (fast-simplification, as trimesh uses) to at most ``face_budget`` faces."""
    faces = np.asarray(faces)
    if face_budget is None or len(faces) <= face_budget:
        return np.asarray(verts), faces
    if int(face_budget) < 4:
        raise InputError(f"face_budget must be at least 4, got {face_budget}")
    import fast_simplification

    v, f = fast_simplification.simplify(np.asarray(verts, np.float32), faces.astype(np.int64),
                                        target_count=int(face_budget), agg=aggressiveness)
    return np.asarray(v, np.float32), np.asarray(f, np.int32)


def _clean(verts, faces):
    tri = verts[faces]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    ok = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 2] != faces[:, 0]) & (area > 0)
    return _compact(verts, faces[ok])


def extract_isosurface(field: Field, options: IsosurfaceOptions = IsosurfaceOptions(), *,
                       bbox=None, progress: bool = False) -> IsosurfaceResult:
    """Extract the ``density = threshold`` surface of a field as a clean, outward-oriented Mesh.

    Args:
        field: the Field (``fn(params, points) -> (density, albedo)``).
        options: IsosurfaceOptions (resolution, threshold, second pass, cleaning, decimation).
        bbox: region to search, default ``field.bbox``.
        progress: show progress bars for the grid passes.
    Returns:
        IsosurfaceResult (mesh, level, bbox of the final pass, density range, per-stage timings).
    Raises:
        EmptyIsosurfaceError (an InputError) with the density range and a suggested threshold;
        NumericalError when the field returns NaN, naming the region.
    """
    timings: Dict[str, float] = {}
    box = make_bbox(field.bbox if bbox is None else bbox)
    if isinstance(options.threshold, str) and options.threshold != "auto":
        raise InputError(f"threshold must be a number or 'auto', got {options.threshold!r}")

    def tick(name, t0):
        timings[name] = timings.get(name, 0.0) + time.perf_counter() - t0

    t0 = time.perf_counter()
    grid = evaluate_grid(field, options.resolution, bbox=box, chunk_size=options.chunk_size,
                         progress=progress, description="density grid (pass 1)")
    tick("grid", t0)
    level = auto_threshold(grid.density) if options.threshold == "auto" else float(options.threshold)
    t0 = time.perf_counter()
    verts, faces = marching_cubes(grid, level)
    tick("marching_cubes", t0)

    if options.coarse_to_fine:
        vmin, vmax = verts.min(0), verts.max(0)
        ext = vmax - vmin
        fine = np.stack([np.maximum(vmin - options.margin * ext, box[0]),
                         np.minimum(vmax + options.margin * ext, box[1])]).astype(np.float32)
        # a flat (zero-extent) axis still needs a positive width for the second grid
        flat = fine[1] - fine[0] <= 2 * grid.spacing
        fine[0, flat] = np.maximum(fine[0, flat] - grid.spacing[flat], box[0, flat])
        fine[1, flat] = np.minimum(fine[1, flat] + grid.spacing[flat], box[1, flat])
        t0 = time.perf_counter()
        grid = evaluate_grid(field, options.resolution, bbox=fine, chunk_size=options.chunk_size,
                             progress=progress, description="density grid (pass 2)")
        tick("grid", t0)
        t0 = time.perf_counter()
        verts, faces = marching_cubes(grid, level)
        tick("marching_cubes", t0)

    t0 = time.perf_counter()
    verts, faces = _clean(verts, faces)
    verts, faces = remove_small_components(verts, faces, options.min_component_faces)
    verts, faces = orient_outward(verts, faces, grid)
    tick("cleanup", t0)
    if options.face_budget is not None:
        t0 = time.perf_counter()
        verts, faces = decimate(verts, faces, options.face_budget)
        verts, faces = _clean(verts, faces)
        verts, faces = orient_outward(verts, faces, grid)
        tick("decimate", t0)
    mesh = Mesh.create(verts, faces)
    rng = (float(grid.density.min()), float(grid.density.max()))
    return IsosurfaceResult(mesh, level, grid.bbox, rng, timings)
