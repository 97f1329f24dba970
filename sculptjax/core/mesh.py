"""Triangle mesh pytree with optional per-corner UVs, texture and vertex colours.

Notation: V vertices, F faces, T uv points, C colour channels.
UV convention (trimesh / OBJ): u to the right, v up, so v = 0 is the *bottom* row of the texture
image and v = 1 its top row. ``sculptjax.raster.texture`` samples with this convention.
"""

from __future__ import annotations

from typing import Optional

import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Float, Int

from sculptjax.core.arrays import device_array
from sculptjax.errors import InputError

__all__ = ["Mesh", "validate_faces"]


def validate_faces(faces: np.ndarray, num_vertices: int, name: str = "faces") -> np.ndarray:
    """Check an (F, 3) integer face array against a vertex count; return it as int32.

    Raises InputError naming the first bad face, before any native library sees it (libigl
    segfaults on out-of-range indices).
    """
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise InputError(f"{name} must have shape (F, 3), got {faces.shape}")
    if faces.size and not np.issubdtype(faces.dtype, np.integer):
        if not np.all(np.equal(np.mod(faces, 1), 0)):
            raise InputError(f"{name} must hold integer indices, got dtype {faces.dtype}")
    faces = faces.astype(np.int64)
    if faces.size:
        bad = np.nonzero((faces < 0) | (faces >= num_vertices))
        if bad[0].size:
            f = int(bad[0][0])
            raise InputError(
                f"{name}[{f}] = {faces[f].tolist()} indexes outside 0..{num_vertices - 1} "
                f"({bad[0].size} bad indices in all); fix the mesh or its face list"
            )
    return faces.astype(np.int32)


@struct.dataclass
class Mesh:
    """A triangle mesh.

    Fields:
        vertices: (V, 3) float32 positions in world units.
        faces: (F, 3) int32 vertex indices, counter-clockwise seen from outside.
        uvs: (T, 2) float32 texture coordinates, or None.
        uv_faces: (F, 3) int32 indices into ``uvs`` per face corner, or None.
        texture: (H, W, C) float32 texture image in [0, 1] (row 0 is the top), or None.
        vertex_colors: (V, C) float32 colours in [0, 1], or None.

    Build with ``Mesh.create`` (validates on the host); the dataclass itself does no checks so
    that it can be rebuilt inside jit by ``replace``.
    """

    vertices: Float[Array, "V 3"]
    faces: Int[Array, "F 3"]
    uvs: Optional[Float[Array, "T 2"]] = None
    uv_faces: Optional[Int[Array, "F 3"]] = None
    texture: Optional[Float[Array, "H W C"]] = None
    vertex_colors: Optional[Float[Array, "V C"]] = None

    @classmethod
    def create(
        cls,
        vertices,
        faces,
        uvs=None,
        uv_faces=None,
        texture=None,
        vertex_colors=None,
    ) -> "Mesh":
        """Validate shapes, dtypes, indices and finiteness, then build a Mesh of jax arrays."""
        v = np.asarray(vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3:
            raise InputError(f"vertices must have shape (V, 3), got {v.shape}")
        if not np.all(np.isfinite(v)):
            i = int(np.nonzero(~np.all(np.isfinite(v), axis=1))[0][0])
            raise InputError(f"vertices[{i}] = {v[i].tolist()} is not finite; remove NaN/inf vertices")
        f = validate_faces(faces, v.shape[0])
        t = tf = tex = vc = None
        if (uvs is None) != (uv_faces is None):
            raise InputError("uvs and uv_faces must be given together (per-corner UVs need both)")
        if uvs is not None:
            t = np.asarray(uvs, dtype=np.float32)
            if t.ndim != 2 or t.shape[1] != 2:
                raise InputError(f"uvs must have shape (T, 2), got {t.shape}")
            if not np.all(np.isfinite(t)):
                raise InputError("uvs contain NaN or inf")
            tf = validate_faces(uv_faces, t.shape[0], name="uv_faces")
            if tf.shape != f.shape:
                raise InputError(f"uv_faces has shape {tf.shape} but faces has {f.shape}")
        if texture is not None:
            tex = np.asarray(texture, dtype=np.float32)
            if tex.ndim != 3 or tex.shape[2] not in (1, 3, 4) or min(tex.shape[:2]) < 1:
                raise InputError(f"texture must be an (H, W, C) image with C in 1, 3, 4; got {tex.shape}")
        if vertex_colors is not None:
            vc = np.asarray(vertex_colors, dtype=np.float32)
            if vc.ndim != 2 or vc.shape[0] != v.shape[0]:
                raise InputError(f"vertex_colors must have shape (V, C) with V = {v.shape[0]}, got {vc.shape}")
        arr = lambda a: None if a is None else device_array(a)  # compiles nothing (core.arrays)
        return cls(device_array(v, jnp.float32), arr(f), arr(t), arr(tf), arr(tex), arr(vc))

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def has_texture(self) -> bool:
        return self.uvs is not None and self.texture is not None

    def corner_uvs(self) -> Float[Array, "F 3 2"]:
        """UV coordinates of each face corner, (F, 3, 2)."""
        if self.uvs is None:
            raise InputError("this mesh has no UVs")
        return self.uvs[self.uv_faces]

    def transformed(self, matrix: Float[Array, "4 4"]) -> "Mesh":
        """The mesh with an affine 4x4 transform applied to its vertices."""
        m = jnp.asarray(matrix, self.vertices.dtype)
        return self.replace(vertices=self.vertices @ m[:3, :3].T + m[:3, 3])
