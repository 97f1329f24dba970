"""The field interface the extractor works against, and analytic fields to test it with.

A *field* is a pure function ``fn(params, points) -> (density, albedo)`` with its parameters
explicit, plus the axis-aligned scene bound it lives in. The trained NeRF (``sculptjax.nerf``)
and the voxel route for meshes (``sculptjax.extract.voxelize``) both produce one, so the same
isosurface / atlas / bake path serves both.

Notation:
    N       number of query points
    p       (N, 3) world points (z up)
    s       signed distance, negative inside
    sigma   volume density (threestudio's ``density``), >= 0, large inside
    alpha, beta  VolSDF's density scale and sharpness:  sigma = alpha * Psi_beta(-s)
            (Yariv et al. 2021, eq. 2-3), with Psi_beta the Laplace CDF of scale beta.
            At the surface sigma = alpha / 2, so alpha = 50 puts the surface exactly at
            threestudio's default isosurface threshold 25.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, Tuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Float

from sculptjax.errors import InputError

__all__ = [
    "Field",
    "FieldFn",
    "make_bbox",
    "sdf_to_density",
    "procedural_albedo",
    "sphere_sdf",
    "torus_sdf",
    "sdf_field",
    "sphere_field",
    "torus_field",
]

FieldFn = Callable[[Any, Float[Array, "N 3"]], Tuple[Float[Array, "N"], Float[Array, "N 3"]]]


@struct.dataclass
class Field:
    """A density/albedo field with explicit parameters and its scene bound.

    Fields:
        fn: ``fn(params, points (N, 3)) -> (density (N,), albedo (N, 3))``, pure and jit-able;
            density >= 0 (volume density, large inside), albedo in [0, 1]. Static.
        params: the pytree ``fn`` is applied with (traced).
        bbox: (2, 3) float32 ``[min corner, max corner]`` of the region the field is defined on.
    """

    fn: FieldFn = struct.field(pytree_node=False)
    params: Any
    bbox: Float[Array, "2 3"]

    def __call__(self, points: Float[Array, "N 3"]):
        return self.fn(self.params, points)

    def density(self, points: Float[Array, "N 3"]) -> Float[Array, "N"]:
        return self.fn(self.params, points)[0]

    def albedo(self, points: Float[Array, "N 3"]) -> Float[Array, "N 3"]:
        return self.fn(self.params, points)[1]


def make_bbox(bound) -> np.ndarray:
    """A (2, 3) float32 bbox from a radius ``r`` (the cube [-r, r]^3) or a (2, 3) array."""
    b = np.asarray(bound, dtype=np.float64)
    if b.ndim == 0:
        if not np.isfinite(b) or b <= 0:
            raise InputError(f"scene bound radius must be a positive number, got {bound}")
        b = np.array([[-b] * 3, [b] * 3])
    if b.shape != (2, 3) or not np.all(np.isfinite(b)):
        raise InputError(f"bbox must be a radius or a finite (2, 3) [min, max] array, got shape {b.shape}")
    if np.any(b[1] <= b[0]):
        raise InputError(f"bbox max {b[1].tolist()} must exceed min {b[0].tolist()} on every axis")
    return b.astype(np.float32)


def sdf_to_density(sdf: Float[Array, "N"], alpha=50.0, beta=0.02) -> Float[Array, "N"]:
    """VolSDF density ``alpha * Psi_beta(-sdf)`` (Laplace CDF), alpha/2 on the surface.

    Args:
        sdf: (N,) signed distance, negative inside.
        alpha: density scale (traced); inside tends to alpha, outside to 0.
        beta: transition width in world units (traced), > 0.
    Returns:
        (N,) density in [0, alpha].
    """
    s = -sdf
    alpha = jnp.asarray(alpha, sdf.dtype)
    beta = jnp.asarray(beta, sdf.dtype)
    half = jnp.asarray(0.5, sdf.dtype)
    psi = half + half * jnp.sign(s) * (1.0 - jnp.exp(-jnp.abs(s) / beta))
    return alpha * psi


def procedural_albedo(points: Float[Array, "N 3"], freq=3.0, phase=(0.0, 2.1, 4.2)) -> Float[Array, "N 3"]:
    """A smooth colour pattern: channel c = 0.5 + 0.4 sin(freq·(x + y + z)_c + phase_c).

    Each channel uses a different axis mix so the pattern is not constant along any direction.
    Band-limited (frequency ``freq`` radians per unit), so a texture bake can match it closely.
    """
    freq = jnp.asarray(freq, points.dtype)
    phase = jnp.asarray(phase, points.dtype)
    mix = jnp.array([[1.0, 0.5, 0.25], [-0.5, 1.0, 0.5], [0.25, -0.5, 1.0]], points.dtype)
    return 0.5 + 0.4 * jnp.sin(freq * (points @ mix) + phase)


def sphere_sdf(params, points: Float[Array, "N 3"]) -> Float[Array, "N"]:
    """Signed distance to the sphere ``params = {'center': (3,), 'radius': ()}``."""
    return jnp.linalg.norm(points - params["center"], axis=-1) - params["radius"]


def torus_sdf(params, points: Float[Array, "N 3"]) -> Float[Array, "N"]:
    """Signed distance to a torus around the z axis: ``{'center', 'major', 'minor'}`` radii."""
    q = points - params["center"]
    ring = jnp.linalg.norm(q[:, :2], axis=-1) - params["major"]
    return jnp.sqrt(ring * ring + q[:, 2] * q[:, 2]) - params["minor"]


@functools.cache
def _sdf_field_fn(sdf_fn):
    def fn(params, points):
        s = sdf_fn(params["sdf"], points)
        dens = sdf_to_density(s, params["alpha"], params["beta"])
        alb = procedural_albedo(points, params["albedo_freq"], params["albedo_phase"])
        return dens, alb

    return fn


def sdf_field(sdf_fn, sdf_params, *, bound=1.0, alpha=50.0, beta=0.02, albedo_freq=3.0,
              albedo_phase=(0.0, 2.1, 4.2)) -> Field:
    """A Field whose density is ``sdf_to_density(sdf_fn(sdf_params, p))`` with procedural albedo.

    ``sdf_fn(params, points (N, 3)) -> (N,)`` must be pure. The same ``sdf_fn`` always yields
    the same field function object, so fields differing only in parameters share compilations.
    """
    fn = _sdf_field_fn(sdf_fn)
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    params = {
        "sdf": jax.tree_util.tree_map(f32, sdf_params, is_leaf=lambda x: isinstance(x, (tuple, list))),
        "alpha": f32(alpha),
        "beta": f32(beta),
        "albedo_freq": f32(albedo_freq),
        "albedo_phase": f32(albedo_phase),
    }
    if float(beta) <= 0:
        raise InputError(f"beta (density transition width) must be positive, got {beta}")
    return Field(fn, params, jnp.asarray(make_bbox(bound)))


def sphere_field(radius=0.6, center=(0.0, 0.0, 0.0), **kw) -> Field:
    """Analytic sphere field (density from its SDF, procedural albedo); see ``sdf_field``."""
    if float(radius) <= 0:
        raise InputError(f"sphere radius must be positive, got {radius}")
    return sdf_field(sphere_sdf, {"center": center, "radius": radius}, **kw)


def torus_field(major=0.55, minor=0.22, center=(0.0, 0.0, 0.0), **kw) -> Field:
    """Analytic torus field around the z axis (major/minor radii); see ``sdf_field``."""
    if not 0 < float(minor) < float(major):
        raise InputError(f"torus needs 0 < minor < major, got minor={minor}, major={major}")
    return sdf_field(torus_sdf, {"center": center, "major": major, "minor": minor}, **kw)
