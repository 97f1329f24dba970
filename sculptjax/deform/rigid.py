"""Rigid and similarity edits with exact quantities (the paper's rotation / translation / scale).

All edits are 4x4 object-to-world matrices (compose them by matrix product, apply them with
``apply_transform`` or put them in ``SceneObject.transform``). Angles are degrees, distances world
units. A rotation turns about an axis through a centre (default: the object's area-weighted
surface centroid); the axis is a world axis ('x', 'y', 'z' or a 3-vector) or, with ``camera``, a
camera axis: camera 'x' points right in the image, 'y' up, 'z' toward the viewer (OpenGL view
space), so +degrees about camera 'z' turn the object counter-clockwise on screen.
"""

from __future__ import annotations

from typing import Optional, Union

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from sculptjax.core.camera import Camera
from sculptjax.deform.rotations import rotation_about_axis
from sculptjax.errors import InputError

__all__ = ["surface_centroid", "rotation_transform", "translation_transform", "scale_transform",
           "apply_transform", "axis_vector"]

_NAMED = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def surface_centroid(vertices: Float[Array, "V 3"], faces: Optional[Int[Array, "F 3"]] = None) -> Float[Array, "3"]:
    """Area-weighted centroid of the surface (vertex mean when ``faces`` is None)."""
    arr = lambda a: a if isinstance(a, (jax.Array, np.ndarray)) else np.asarray(a)  # noqa: E731
    if faces is None:
        return jnp.mean(arr(vertices), 0)
    return _area_weighted_centroid(arr(vertices), arr(faces))


@jax.jit  # one program, where op by op each array operation compiled for every new mesh size
def _area_weighted_centroid(v, faces):
    p = v[faces]
    a = 0.5 * jnp.linalg.norm(jnp.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=-1)
    return jnp.sum(a[:, None] * p.mean(1), 0) / jnp.sum(a)


def axis_vector(axis: Union[str, Float[Array, "3"]], camera: Optional[Camera] = None, *,
                dtype=jnp.float32) -> Float[Array, "3"]:
    """Unit world-space axis from a name or vector, optionally given in the camera's frame."""
    if isinstance(axis, str):
        key = axis.lower()
        if key not in _NAMED:
            raise InputError(f"axis must be 'x', 'y', 'z' or a 3-vector, got {axis!r}")
        a = jnp.asarray(_NAMED[key], dtype)
    else:
        a = jnp.asarray(axis, dtype)
        if a.shape != (3,):
            raise InputError(f"axis must be a 3-vector, got shape {a.shape}")
        if not isinstance(a, jax.core.Tracer) and not np.any(np.asarray(a) != 0):
            raise InputError("axis must be non-zero")
    if camera is not None:
        a = camera.world_to_camera[:3, :3].T.astype(dtype) @ a  # camera axis in world coordinates
    return a / jnp.linalg.norm(a)


def rotation_transform(axis, degrees, center: Float[Array, "3"], camera: Optional[Camera] = None, *,
                       dtype=jnp.float32) -> Float[Array, "4 4"]:
    """4x4 rotation by ``degrees`` (traced is fine) about ``axis`` through ``center``."""
    R = rotation_about_axis(axis_vector(axis, camera, dtype=dtype), jnp.asarray(degrees, dtype))
    c = jnp.asarray(center, dtype)
    T = jnp.eye(4, dtype=dtype).at[:3, :3].set(R)
    return T.at[:3, 3].set(c - R @ c)


def translation_transform(by: Float[Array, "3"], *, dtype=jnp.float32) -> Float[Array, "4 4"]:
    """4x4 translation by a world vector."""
    b = jnp.asarray(by, dtype)
    if b.shape != (3,):
        raise InputError(f"translation must be a 3-vector, got shape {b.shape}")
    return jnp.eye(4, dtype=dtype).at[:3, 3].set(b)


def scale_transform(factor, center: Float[Array, "3"], *, dtype=jnp.float32) -> Float[Array, "4 4"]:
    """4x4 scaling about ``center`` by a scalar or per-axis (3,) factor (must be positive)."""
    f = jnp.broadcast_to(jnp.asarray(factor, dtype), (3,))
    if not isinstance(f, jax.core.Tracer) and np.any(np.asarray(f) <= 0):
        raise InputError(f"scale factors must be positive, got {factor}")
    c = jnp.asarray(center, dtype)
    return jnp.eye(4, dtype=dtype).at[:3, :3].set(jnp.diag(f)).at[:3, 3].set(c - f * c)


def apply_transform(vertices: Float[Array, "V 3"], T: Float[Array, "4 4"]) -> Float[Array, "V 3"]:
    """Apply an affine 4x4 transform to points."""
    T = jnp.asarray(T, vertices.dtype)
    return vertices @ T[:3, :3].T + T[:3, 3]
