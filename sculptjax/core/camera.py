"""Pinhole cameras with the conventions of docs/architecture.md.

World: right-handed, z up. ``Camera.from_spherical(e, a, d, fovy)`` sits at
``d · (cos e cos a, cos e sin a, sin e)`` (degrees; azimuth 0 on +x, turning toward +y), looks at
the origin with +z up. View space is OpenGL's (x right, y up, looking down -z); the projection
matrix maps it to OpenGL clip space (NDC x, y, z in [-1, 1], z = -1 at the near plane).

Pixels: row 0 at the top; pixel (row i, col j) has its centre at (x, y) = (j + 0.5, i + 0.5).
Intrinsics fx, fy, cx, cy are in that pixel frame, so a view-space point p projects to
``x = cx + fx · p_x / (-p_z)``, ``y = cy - fy · p_y / (-p_z)``.

OpenCV / COLMAP: camera x right, y down, z forward, ``x_cam = R · x_world + t``. OpenCV puts the
centre of the top-left pixel at (0, 0), COLMAP at (0.5, 0.5); ``to_opencv``/``from_opencv`` take
the convention as an argument.
"""

from __future__ import annotations

from typing import Tuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Float

from sculptjax.errors import InputError

__all__ = ["Camera", "look_at", "sample_spherical_cameras", "spherical_position"]

_GL_TO_CV = np.diag(np.array([1.0, -1.0, -1.0], np.float32))  # numpy: importing compiles nothing


def spherical_position(elevation_deg, azimuth_deg, distance) -> Float[Array, "... 3"]:
    """World position d·(cos e cos a, cos e sin a, sin e) for angles in degrees."""
    e = jnp.deg2rad(jnp.asarray(elevation_deg, jnp.float32))
    a = jnp.deg2rad(jnp.asarray(azimuth_deg, jnp.float32))
    d = jnp.asarray(distance, jnp.float32)
    return jnp.stack([d * jnp.cos(e) * jnp.cos(a), d * jnp.cos(e) * jnp.sin(a), d * jnp.sin(e)], -1)


def look_at(eye, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)) -> Float[Array, "4 4"]:
    """World-to-camera (OpenGL view) matrix of a camera at ``eye`` looking at ``target``.

    When ``up`` is parallel to the viewing direction (looking straight down or up), the world
    y axis is used as a fallback up vector so the matrix stays finite.
    """
    eye = jnp.asarray(eye, jnp.float32)
    target = jnp.asarray(target, jnp.float32)
    up = jnp.asarray(up, jnp.float32)
    forward = target - eye
    forward = forward / jnp.linalg.norm(forward)
    right = jnp.cross(forward, up)
    rn = jnp.linalg.norm(right)
    alt = jnp.cross(forward, jnp.array([0.0, 1.0, 0.0], jnp.float32))
    right = jnp.where(rn > 1e-6, right / jnp.maximum(rn, 1e-12), alt / jnp.linalg.norm(alt))
    true_up = jnp.cross(right, forward)
    rot = jnp.stack([right, true_up, -forward])  # rows: camera axes in world coordinates
    view = jnp.eye(4, dtype=jnp.float32)
    view = view.at[:3, :3].set(rot).at[:3, 3].set(-rot @ eye)
    return view


@struct.dataclass
class Camera:
    """A pinhole camera.

    Fields (all traced except the image size):
        world_to_camera: (4, 4) OpenGL view matrix.
        fx, fy, cx, cy: intrinsics in pixels (see the module docstring for the pixel frame).
        near, far: clip planes (positive distances along the viewing axis).
        width, height: image size in pixels (static: they fix array shapes).
    """

    world_to_camera: Float[Array, "4 4"]
    fx: Float[Array, ""]
    fy: Float[Array, ""]
    cx: Float[Array, ""]
    cy: Float[Array, ""]
    near: Float[Array, ""]
    far: Float[Array, ""]
    width: int = struct.field(pytree_node=False)
    height: int = struct.field(pytree_node=False)

    # ----------------------------------------------------------------- constructors
    @classmethod
    def create(cls, world_to_camera, *, width: int, height: int, fovy=None, focal=None,
               fx=None, fy=None, cx=None, cy=None, near=0.1, far=100.0) -> "Camera":
        """Build a camera from a view matrix and either ``fovy`` (degrees), ``focal`` or fx/fy."""
        width, height = _check_size(width, height)
        if sum(x is not None for x in (fovy, focal, fx)) != 1:
            raise InputError("give exactly one of fovy (degrees), focal (pixels) or fx/fy")
        if fovy is not None:
            fovy_f = float(fovy) if not isinstance(fovy, jax.Array) else fovy
            if not isinstance(fovy_f, jax.Array) and not (0.0 < fovy_f < 180.0):
                raise InputError(f"fovy must be in (0, 180) degrees, got {fovy}")
            fy_v = 0.5 * height / jnp.tan(0.5 * jnp.deg2rad(jnp.asarray(fovy, jnp.float32)))
            fx_v = fy_v
        elif focal is not None:
            fx_v = fy_v = jnp.asarray(focal, jnp.float32)
        else:
            fx_v = jnp.asarray(fx, jnp.float32)
            fy_v = jnp.asarray(fx if fy is None else fy, jnp.float32)
        w2c = jnp.asarray(world_to_camera, jnp.float32)
        if w2c.shape != (4, 4):
            raise InputError(f"world_to_camera must be 4x4, got {w2c.shape}")
        if not isinstance(near, jax.Array) and not (0 < float(near) < float(far)):
            raise InputError(f"need 0 < near < far, got near={near}, far={far}")
        f32 = lambda x: jnp.asarray(x, jnp.float32)
        return cls(w2c, f32(fx_v), f32(fy_v), f32(width / 2 if cx is None else cx),
                   f32(height / 2 if cy is None else cy), f32(near), f32(far), width, height)

    @classmethod
    def from_spherical(cls, elevation, azimuth, distance, fovy, *, width: int = 512,
                       height: int | None = None, near: float = 0.1, far: float = 100.0) -> "Camera":
        """Camera on a sphere around the origin (threestudio / Zero-1-to-3), angles in degrees."""
        if not isinstance(distance, jax.Array) and float(distance) <= 0:
            raise InputError(f"distance must be positive, got {distance}")
        eye = spherical_position(elevation, azimuth, distance)
        return cls.create(look_at(eye), width=width, height=width if height is None else height,
                          fovy=fovy, near=near, far=far)

    @classmethod
    def from_opencv(cls, K, R, t, *, width: int, height: int, convention: str = "opencv",
                    near: float = 0.1, far: float = 100.0) -> "Camera":
        """From OpenCV/COLMAP intrinsics K (3x3) and extrinsics x_cam = R x_world + t."""
        off = _pixel_offset(convention)
        K = jnp.asarray(K, jnp.float32)
        rot = _GL_TO_CV @ jnp.asarray(R, jnp.float32)
        trans = _GL_TO_CV @ jnp.asarray(t, jnp.float32).reshape(3)
        w2c = jnp.eye(4, dtype=jnp.float32).at[:3, :3].set(rot).at[:3, 3].set(trans)
        return cls.create(w2c, width=width, height=height, fx=K[0, 0], fy=K[1, 1],
                          cx=K[0, 2] + off, cy=K[1, 2] + off, near=near, far=far)

    # ----------------------------------------------------------------- matrices
    @property
    def camera_to_world(self) -> Float[Array, "4 4"]:
        rot = self.world_to_camera[:3, :3]
        t = self.world_to_camera[:3, 3]
        return jnp.eye(4, dtype=jnp.float32).at[:3, :3].set(rot.T).at[:3, 3].set(-rot.T @ t)

    @property
    def position(self) -> Float[Array, "3"]:
        """Camera centre in world coordinates."""
        return self.camera_to_world[:3, 3]

    @property
    def fovy(self) -> Float[Array, ""]:
        """Vertical field of view in degrees."""
        return jnp.rad2deg(2.0 * jnp.arctan(0.5 * self.height / self.fy))

    def view_matrix(self) -> Float[Array, "4 4"]:
        return self.world_to_camera

    def projection_matrix(self) -> Float[Array, "4 4"]:
        """OpenGL projection from view space to clip space for this camera's intrinsics."""
        w, h, n, f = self.width, self.height, self.near, self.far
        z = jnp.zeros((), jnp.float32)
        return jnp.array(
            [
                [2 * self.fx / w, z, 1 - 2 * self.cx / w, z],
                [z, 2 * self.fy / h, 2 * self.cy / h - 1, z],
                [z, z, -(f + n) / (f - n), -2 * f * n / (f - n)],
                [z, z, -1.0 + z, z],
            ]
        )

    def full_projection(self) -> Float[Array, "4 4"]:
        """Clip-from-world matrix, ``projection @ view``."""
        return self.projection_matrix() @ self.world_to_camera

    def to_view(self, points: Float[Array, "N 3"]) -> Float[Array, "N 3"]:
        """World points in view space."""
        m = self.world_to_camera
        return points @ m[:3, :3].T + m[:3, 3]

    def to_clip(self, points: Float[Array, "N 3"]) -> Float[Array, "N 4"]:
        """World points in homogeneous clip space (what ``sculptjax.raster.rasterize`` eats)."""
        homo = jnp.concatenate([points, jnp.ones_like(points[..., :1])], -1)
        return homo @ self.full_projection().T

    def project(self, points: Float[Array, "N 3"]) -> Tuple[Float[Array, "N 2"], Float[Array, "N"]]:
        """World points to pixel coordinates (x, y) = (column, row) and camera-space depth z > 0."""
        p = self.to_view(points)
        depth = -p[..., 2]
        x = self.cx + self.fx * p[..., 0] / depth
        y = self.cy - self.fy * p[..., 1] / depth
        return jnp.stack([x, y], -1), depth

    def unproject(self, pixels: Float[Array, "N 2"], depth: Float[Array, "N"]) -> Float[Array, "N 3"]:
        """Pixel coordinates (x, y) with camera-space depth back to world points."""
        xv = (pixels[..., 0] - self.cx) / self.fx * depth
        yv = -(pixels[..., 1] - self.cy) / self.fy * depth
        pv = jnp.stack([xv, yv, -depth], -1)
        c2w = self.camera_to_world
        return pv @ c2w[:3, :3].T + c2w[:3, 3]

    def ray_directions(self) -> Float[Array, "H W 3"]:
        """Unit world-space ray direction through every pixel centre."""
        j, i = jnp.meshgrid(jnp.arange(self.width, dtype=jnp.float32) + 0.5,
                            jnp.arange(self.height, dtype=jnp.float32) + 0.5)
        d = jnp.stack([(j - self.cx) / self.fx, -(i - self.cy) / self.fy, -jnp.ones_like(j)], -1)
        d = d @ self.camera_to_world[:3, :3].T
        return d / jnp.linalg.norm(d, axis=-1, keepdims=True)

    def to_opencv(self, convention: str = "opencv"):
        """Return (K, R, t) with ``x_cam = R x_world + t`` in OpenCV's axes (y down, z forward)."""
        off = _pixel_offset(convention)
        K = jnp.array([[self.fx, 0.0, self.cx - off], [0.0, self.fy, self.cy - off], [0.0, 0.0, 1.0]])
        R = _GL_TO_CV @ self.world_to_camera[:3, :3]
        t = _GL_TO_CV @ self.world_to_camera[:3, 3]
        return K, R, t

    def resized(self, width: int, height: int | None = None) -> "Camera":
        """The same camera with the image scaled to a new size (intrinsics scaled)."""
        height = width if height is None else height
        width, height = _check_size(width, height)
        sx, sy = width / self.width, height / self.height
        return Camera(self.world_to_camera, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy,
                      self.near, self.far, width, height)


def sample_spherical_cameras(key, n: int, *, elevation_range=(-10.0, 80.0),
                             azimuth_range=(-180.0, 180.0), distance_range=(3.8, 3.8),
                             fovy_range=(20.0, 20.0), width: int = 64, height: int | None = None,
                             near: float = 0.1, far: float = 100.0):
    """Sample ``n`` cameras uniformly in the given ranges (degrees) with an explicit PRNG key.

    Returns (cameras, (elevation, azimuth, distance)) where ``cameras`` is a batched Camera whose
    traced fields carry a leading axis of size n (vmap over it), and the angles are (n,) arrays.
    """
    height = width if height is None else height
    k1, k2, k3, k4 = jax.random.split(key, 4)
    u = lambda k, r: jax.random.uniform(k, (n,), jnp.float32, r[0], r[1])
    ele, azi, dist, fovy = u(k1, elevation_range), u(k2, azimuth_range), u(k3, distance_range), u(k4, fovy_range)
    make = lambda e, a, d, f: Camera.from_spherical(e, a, d, f, width=width, height=height, near=near, far=far)
    return jax.vmap(make)(ele, azi, dist, fovy), (ele, azi, dist)


def _check_size(width, height):
    w, h = int(width), int(height)
    if w < 1 or h < 1:
        raise InputError(f"image size must be positive, got {width}x{height}")
    return w, h


def _pixel_offset(convention: str) -> float:
    if convention == "opencv":
        return 0.5
    if convention == "colmap":
        return 0.0
    raise InputError(f"convention must be 'opencv' or 'colmap', got {convention!r}")

