"""Core pytree types and cameras."""

from sculptjax.core.camera import Camera, look_at, sample_spherical_cameras, spherical_position
from sculptjax.core.mesh import Mesh, validate_faces
from sculptjax.core.scene import Scene, SceneObject
from sculptjax.core.skeleton import Skeleton

__all__ = ["Camera", "look_at", "sample_spherical_cameras", "spherical_position", "Mesh",
           "validate_faces", "Scene", "SceneObject", "Skeleton"]
