"""Evaluate a field on a regular grid in jit-compiled chunks of bounded memory.

Notation:
    R = (Rx, Ry, Rz)  grid resolution (points per axis, vertex-centred: the first and last
                      points lie on the bbox faces, spacing (max - min) / (R - 1))
    C                 chunk size (points per jit call); peak memory is C x (field features),
                      never R^3 x features. Grid points are generated *inside* the jitted chunk
                      from their flat index, so no R^3 x 3 coordinate array exists either.

The grid is indexed ``grid[i, j, k]`` = field at ``min + (i, j, k) * spacing`` (x, y, z order),
which is what ``skimage.measure.marching_cubes`` expects with ``spacing``.
"""

from __future__ import annotations

import functools
from typing import Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from sculptjax.errors import InputError, NumericalError
from sculptjax.extract.field import Field, make_bbox

__all__ = ["DensityGrid", "evaluate_grid", "grid_resolution", "grid_spacing", "evaluate_points"]


@struct.dataclass
class DensityGrid:
    """A field sampled on a grid (host numpy arrays: they feed marching cubes on the CPU).

    Fields:
        density: (Rx, Ry, Rz) float32.
        albedo: (Rx, Ry, Rz, 3) float32, or None when not requested.
        bbox: (2, 3) float32 [min, max]; grid point (i, j, k) sits at min + (i, j, k) * spacing.
    """

    density: np.ndarray
    albedo: Optional[np.ndarray]
    bbox: np.ndarray

    @property
    def resolution(self) -> Tuple[int, int, int]:
        return tuple(int(r) for r in self.density.shape)

    @property
    def spacing(self) -> np.ndarray:
        return grid_spacing(self.bbox, self.resolution)


def grid_resolution(resolution) -> Tuple[int, int, int]:
    """Normalise an int or a 3-tuple to a 3-tuple of ints >= 2."""
    r = (resolution,) * 3 if np.ndim(resolution) == 0 else tuple(resolution)
    if len(r) != 3 or any(int(x) != x or int(x) < 2 for x in r):
        raise InputError(f"grid resolution must be an int >= 2 or three of them, got {resolution}")
    return tuple(int(x) for x in r)


def grid_spacing(bbox, resolution) -> np.ndarray:
    """(3,) distance between neighbouring grid points."""
    b = np.asarray(bbox, np.float64)
    return ((b[1] - b[0]) / (np.asarray(resolution, np.float64) - 1)).astype(np.float32)


@functools.partial(jax.jit, static_argnames=("fn", "shape", "chunk", "with_albedo"))
def _eval_chunk(fn, params, bbox, start, *, shape, chunk, with_albedo):
    total = shape[0] * shape[1] * shape[2]
    idx = jnp.minimum(start + jnp.arange(chunk, dtype=jnp.int32), total - 1)
    i, j, k = jnp.unravel_index(idx, shape)
    ijk = jnp.stack([i, j, k], -1).astype(jnp.float32)
    denom = jnp.asarray([shape[0] - 1, shape[1] - 1, shape[2] - 1], jnp.float32)
    pts = bbox[0] + ijk / denom * (bbox[1] - bbox[0])
    dens, alb = fn(params, pts)
    dens = jnp.asarray(dens, jnp.float32).reshape(chunk)
    if with_albedo:
        return dens, jnp.asarray(alb, jnp.float32).reshape(chunk, 3)
    return dens, None


@functools.partial(jax.jit, static_argnames=("fn",))
def _eval_points(fn, params, pts):
    d, a = fn(params, pts)
    return jnp.asarray(d, jnp.float32).reshape(pts.shape[0]), jnp.asarray(a, jnp.float32).reshape(pts.shape[0], 3)


def evaluate_points(field: Field, points, *, chunk_size: int = 1 << 17):
    """Field at arbitrary (N, 3) points in fixed-size jit chunks -> numpy (density (N,), albedo (N, 3)).

    The last chunk is padded, so one compilation serves any N.
    """
    pts = np.asarray(points, np.float32).reshape(-1, 3)
    n = pts.shape[0]
    chunk = int(max(1, min(chunk_size, n)))
    dens = np.empty((n,), np.float32)
    alb = np.empty((n, 3), np.float32)
    for s in range(0, n, chunk):
        block = pts[s:s + chunk]
        m = block.shape[0]
        if m < chunk:
            block = np.concatenate([block, np.repeat(block[-1:], chunk - m, 0)], 0)
        d, a = _eval_points(field.fn, field.params, jnp.asarray(block))
        dens[s:s + m] = np.asarray(d)[:m]
        alb[s:s + m] = np.asarray(a)[:m]
    return dens, alb


def evaluate_grid(field: Field, resolution=128, *, bbox=None, chunk_size: int = 1 << 18,
                  with_albedo: bool = False, progress: bool = False,
                  description: str = "density grid") -> DensityGrid:
    """Sample ``field`` on a vertex-centred grid over ``bbox`` (default: the field's own bound).

    Args:
        field: the Field to sample.
        resolution: points per axis (int or 3-tuple), e.g. 128 (official run) or 256 (paper).
        bbox: (2, 3) [min, max] or a radius; defaults to ``field.bbox``.
        chunk_size: points per jit call (bounds memory; the last chunk is padded, so one
            compilation serves the whole grid).
        with_albedo: also keep the (R, R, R, 3) albedo.
        progress: show a rich progress bar.
    Returns:
        DensityGrid with host float32 arrays.
    Raises:
        NumericalError if the field returns NaN/inf anywhere, naming how many points and the
        world-space box that contains them.
    """
    shape = grid_resolution(resolution)
    box = make_bbox(field.bbox if bbox is None else bbox)
    total = shape[0] * shape[1] * shape[2]
    chunk = int(min(max(1, chunk_size), total))
    if total >= 2**31:
        raise InputError(f"grid {shape} has {total} points, more than int32 indexing allows")
    dens = np.empty((total,), np.float32)
    alb = np.empty((total, 3), np.float32) if with_albedo else None
    jbox = jnp.asarray(box)
    starts = list(range(0, total, chunk))

    def run(bar=None, task=None):
        pending = None  # keep one chunk in flight while the previous one is copied to the host

        def drain(item):
            s, (d, a) = item
            m = min(chunk, total - s)
            dens[s:s + m] = np.asarray(d)[:m]
            if with_albedo:
                alb[s:s + m] = np.asarray(a)[:m]
            if bar is not None:
                bar.advance(task, m)

        for s in starts:
            out = _eval_chunk(field.fn, field.params, jbox, jnp.int32(s), shape=shape, chunk=chunk,
                              with_albedo=with_albedo)
            if pending is not None:
                drain(pending)
            pending = (s, out)
        drain(pending)

    if progress:
        from rich.progress import BarColumn, Progress, TimeElapsedColumn, TimeRemainingColumn

        with Progress("[progress.description]{task.description}", BarColumn(),
                      "{task.percentage:>3.0f}%", TimeElapsedColumn(), TimeRemainingColumn(),
                      transient=True) as bar:
            task = bar.add_task(f"{description} {shape[0]}x{shape[1]}x{shape[2]}", total=total)
            run(bar, task)
    else:
        run()

    dens = dens.reshape(shape)
    _check_finite(dens, box, shape, "density")
    if with_albedo:
        alb = alb.reshape(shape + (3,))
        _check_finite(alb, box, shape, "albedo")
    return DensityGrid(dens, alb, box)


def _check_finite(values: np.ndarray, box: np.ndarray, shape, what: str) -> None:
    bad = ~np.isfinite(values)
    if bad.ndim == 4:
        bad = bad.any(-1)
    if not bad.any():
        return
    ijk = np.argwhere(bad)
    sp = grid_spacing(box, shape)
    lo = box[0] + ijk.min(0) * sp
    hi = box[0] + ijk.max(0) * sp
    first = box[0] + ijk[0] * sp
    raise NumericalError(
        f"the field returned NaN/inf {what} at {len(ijk)} of {bad.size} grid points, inside the "
        f"region x in [{lo[0]:.4g}, {hi[0]:.4g}], y in [{lo[1]:.4g}, {hi[1]:.4g}], "
        f"z in [{lo[2]:.4g}, {hi[2]:.4g}] (first at {np.round(first, 4).tolist()}); "
        f"check the field there (e.g. a division by zero or an unbounded input)"
    )
