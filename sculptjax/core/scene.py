"""Scene pytree: placed objects, a camera and a background image."""

from __future__ import annotations

from typing import Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Float

from sculptjax.core.camera import Camera
from sculptjax.core.mesh import Mesh
from sculptjax.errors import InputError

__all__ = ["SceneObject", "Scene"]


@struct.dataclass
class SceneObject:
    """A mesh placed in the world by a 4x4 object-to-world transform."""

    mesh: Mesh
    transform: Float[Array, "4 4"]
    name: str = struct.field(pytree_node=False, default="object")

    def world_mesh(self) -> Mesh:
        return self.mesh.transformed(self.transform)


@struct.dataclass
class Scene:
    """Objects, the camera that views them, and an optional (H, W, 3) background in [0, 1]."""

    objects: Tuple[SceneObject, ...]
    camera: Camera
    background: Optional[Float[Array, "H W 3"]] = None

    @classmethod
    def create(cls, objects, camera: Camera, background=None) -> "Scene":
        objs = []
        for k, o in enumerate(objects):
            if isinstance(o, Mesh):
                o = SceneObject(o, jnp.eye(4, dtype=jnp.float32), f"object{k}")
            if not isinstance(o, SceneObject):
                raise InputError(f"scene object {k} must be a Mesh or SceneObject, got {type(o).__name__}")
            t = o.transform
            if tuple(jnp.shape(t)) != (4, 4):
                raise InputError(f"scene object {k} ({o.name}) needs a 4x4 transform, got shape {jnp.shape(t)}")
            # Traced transforms (inside jit/grad) are checked by the renderer, not here.
            if not isinstance(t, jax.core.Tracer) and not np.all(np.isfinite(np.asarray(t))):
                raise InputError(f"scene object {k} ({o.name}) has a non-finite transform")
            objs.append(o)
        bg = None
        if background is not None:
            bg = jnp.asarray(background, jnp.float32)
            if bg.ndim != 3 or bg.shape[2] != 3:
                raise InputError(f"background must be (H, W, 3), got {bg.shape}")
            if bg.shape[:2] != (camera.height, camera.width):
                raise InputError(f"background is {bg.shape[1]}x{bg.shape[0]} but the camera renders "
                                 f"{camera.width}x{camera.height}")
        return cls(tuple(objs), camera, bg)
