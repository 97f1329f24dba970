"""The built-in demo creature: fused primitives, a skeleton, a procedural texture.

Deterministic and download-free. The creature stands upright (z up) facing +x, the direction of
the reference camera (elevation 0, azimuth 0), centred at the origin and fitting in a sphere of
radius 0.6 so that the official reference view (distance 3.8, fovy 20) frames it. Its left is +y.

Geometry: spheres and capsules (convex hulls of two spheres) fused with a manifold3d union, so
the surface is watertight. UVs: a cylindrical projection around the z axis, per corner, with the
seam behind the creature (azimuth 180 degrees, u = 0); u in [0, 1) runs with the azimuth (u = 0.5
faces the reference camera) and v with the height; faces that straddle the seam get u + 1 on
their low corners (sample with wrap='repeat').
Texture: an orange body with a light belly on the front, a darker back, horizontal stripes on the
torso, two eyes and a nose on the face: pose and rotation are visible in any render.
"""

from __future__ import annotations

from dataclasses import dataclass

import manifold3d as m3d
import numpy as np

from sculptjax.core import Camera, Mesh, Skeleton

__all__ = ["DemoAsset", "build_demo_asset", "reference_camera", "DEMO_JOINTS", "demo_texture"]

# (name, parent name, position). Parents precede children.
DEMO_JOINTS = (
    ("pelvis", None, (0.0, 0.0, -0.12)),
    ("spine", "pelvis", (0.0, 0.0, 0.0)),
    ("chest", "spine", (0.0, 0.0, 0.14)),
    ("neck", "chest", (0.0, 0.0, 0.27)),
    ("head", "neck", (0.0, 0.0, 0.38)),
    ("left_shoulder", "chest", (0.0, 0.17, 0.2)),
    ("left_elbow", "left_shoulder", (0.0, 0.34, 0.08)),
    ("left_wrist", "left_elbow", (0.02, 0.44, -0.06)),
    ("right_shoulder", "chest", (0.0, -0.17, 0.2)),
    ("right_elbow", "right_shoulder", (0.0, -0.34, 0.08)),
    ("right_wrist", "right_elbow", (0.02, -0.44, -0.06)),
    ("left_hip", "pelvis", (0.0, 0.09, -0.16)),
    ("left_knee", "left_hip", (0.02, 0.1, -0.34)),
    ("left_ankle", "left_knee", (0.0, 0.1, -0.5)),
    ("right_hip", "pelvis", (0.0, -0.09, -0.16)),
    ("right_knee", "right_hip", (0.02, -0.1, -0.34)),
    ("right_ankle", "right_knee", (0.0, -0.1, -0.5)),
)

_SEGMENTS = 40
_HEAD_CENTRE = np.array([0.0, 0.0, 0.43])
_HEAD_RADIUS = 0.135
_Z_RANGE = (-0.6, 0.6)


@dataclass(frozen=True)
class DemoAsset:
    """The demo creature: a textured watertight mesh, its skeleton and a background image."""

    mesh: Mesh
    skeleton: Skeleton
    background: np.ndarray  # (H, W, 3) float32 in [0, 1]


def reference_camera(size: int = 512) -> Camera:
    """The official code's reference view: elevation 0, azimuth 0, distance 3.8, fovy 20."""
    return Camera.from_spherical(0.0, 0.0, 3.8, 20.0, width=size, height=size)


def _sphere(centre, radius, scale=(1.0, 1.0, 1.0)) -> m3d.Manifold:
    s = m3d.Manifold.sphere(radius, _SEGMENTS).scale(tuple(scale))
    return s.translate(tuple(float(c) for c in centre))


def _capsule(a, b, ra, rb) -> m3d.Manifold:
    return m3d.Manifold.batch_hull([_sphere(a, ra), _sphere(b, rb)])


def _body() -> m3d.Manifold:
    j = {n: np.array(p) for n, _, p in DEMO_JOINTS}
    parts = [
        _sphere((0.0, 0.0, 0.03), 1.0, (0.15, 0.19, 0.25)),  # torso
        _sphere(_HEAD_CENTRE, _HEAD_RADIUS),  # head
        _capsule(j["chest"], j["head"] - (0, 0, 0.05), 0.07, 0.06),  # neck
        _sphere(_HEAD_CENTRE + (0.12, 0.0, -0.02), 0.035),  # nose
        _sphere(_HEAD_CENTRE + (-0.02, 0.09, 0.1), 0.04, (0.6, 1.0, 1.4)),  # left ear
        _sphere(_HEAD_CENTRE + (-0.02, -0.09, 0.1), 0.04, (0.6, 1.0, 1.4)),  # right ear
        _sphere((-0.15, 0.0, -0.12), 0.05),  # tail stub at the back
    ]
    for side in ("left", "right"):
        s, e, w = j[f"{side}_shoulder"], j[f"{side}_elbow"], j[f"{side}_wrist"]
        h, k, a = j[f"{side}_hip"], j[f"{side}_knee"], j[f"{side}_ankle"]
        parts += [
            _capsule(s, e, 0.055, 0.045),
            _capsule(e, w, 0.045, 0.04),
            _sphere(w + (0.0, 0.0, -0.02), 0.05),  # hand
            _capsule(h, k, 0.07, 0.055),
            _capsule(k, a, 0.055, 0.045),
            _sphere(a + (0.05, 0.0, -0.03), 1.0, (0.09, 0.055, 0.04)),  # foot, pointing forward
        ]
    return m3d.Manifold.batch_boolean(parts, m3d.OpType.Add)


def _cylindrical_uvs(vertices: np.ndarray, faces: np.ndarray):
    """Cylindrical UVs with the seam at azimuth 180 degrees (see module docstring).

    One UV per vertex, plus a copy with u + 1 for each vertex used by a face that straddles the
    seam; returns (uvs (T, 2), uv_faces (F, 3)).
    """
    u = (np.arctan2(vertices[:, 1], vertices[:, 0]) / (2 * np.pi) + 0.5) % 1.0  # u = 0.5 faces the camera
    v = (vertices[:, 2] - _Z_RANGE[0]) / (_Z_RANGE[1] - _Z_RANGE[0])
    cu = u[faces]  # (F, 3)
    wraps = ((cu.max(1) - cu.min(1)) > 0.5)[:, None] & (cu < 0.5)
    uvs = np.stack([u, v], -1)
    shifted = np.stack([u + 1.0, v], -1)
    uvs = np.concatenate([uvs, shifted], 0)
    uv_faces = np.where(wraps, faces + len(vertices), faces)
    used, uv_faces = np.unique(uv_faces, return_inverse=True)
    return uvs[used].astype(np.float32), uv_faces.reshape(faces.shape).astype(np.int32)


def demo_texture(size: int = 512) -> np.ndarray:
    """The procedural texture in the cylindrical UV layout, (size, size, 3) float32, row 0 = v 1."""
    v = 1.0 - (np.arange(size) + 0.5) / size  # row 0 is the top of the image (v = 1)
    u = (np.arange(size) + 0.5) / size
    uu, vv = np.meshgrid(u, v)
    theta = uu * 2 * np.pi - np.pi  # azimuth of the surface point (0 at u = 0.5, the front)
    z = _Z_RANGE[0] + vv * (_Z_RANGE[1] - _Z_RANGE[0])
    front = np.cos(theta)  # 1 facing the camera, -1 at the back
    orange = np.array([0.93, 0.52, 0.16])
    back = np.array([0.55, 0.25, 0.12])
    belly = np.array([0.98, 0.87, 0.62])
    t = np.clip(0.5 + 0.9 * front, 0, 1)[..., None]
    img = t * orange + (1 - t) * back
    torso = (z > -0.2) & (z < 0.26)
    stripes = torso & (np.cos(z * 2 * np.pi / 0.07) > 0.55) & (front < 0.6)
    img[stripes] = img[stripes] * 0.35
    belly_m = torso & (front > 0.75) & (np.abs(z - 0.02) < 0.17)
    img[belly_m] = belly
    # Eyes: on the head sphere at azimuth +-0.38 rad, height 0.47 (arc-length metric).
    for side in (-1, 1):
        d_arc = (theta - side * 0.38) * _HEAD_RADIUS
        dz = z - 0.475
        r = np.sqrt(d_arc**2 + dz**2)
        img[r < 0.03] = (1.0, 1.0, 1.0)
        img[r < 0.016] = (0.05, 0.05, 0.1)
    mouth = (np.abs(theta) < 0.35) & (np.abs(z - 0.37) < 0.008)
    img[mouth] = (0.3, 0.05, 0.05)
    return np.clip(img, 0, 1).astype(np.float32)


def demo_background(width: int = 512, height: int | None = None) -> np.ndarray:
    """A procedural backdrop: sky gradient, distant hills and a tiled floor; (H, W, 3) float32."""
    height = width if height is None else height
    y = (np.arange(height) + 0.5)[:, None] / height
    x = (np.arange(width) + 0.5)[None, :] / width
    sky = np.stack([0.55 + 0.3 * y, 0.7 + 0.2 * y, 0.95 - 0.1 * y], -1) * np.ones((1, width, 1))
    horizon = 0.62 + 0.04 * np.sin(9 * x) + 0.02 * np.sin(23 * x + 1.0)
    hills = y > horizon
    img = sky.copy()
    img[np.broadcast_to(hills, img.shape[:2])] = (0.35, 0.55, 0.3)
    floor_top = 0.78
    fy = np.clip((y - floor_top) / (1 - floor_top), 1e-3, 1)
    tiles = ((np.floor((x - 0.5) / fy * 4) + np.floor(1 / fy * 2)) % 2) == 0
    floor = (y > floor_top) & np.ones_like(x, dtype=bool)
    img[floor & tiles] = (0.78, 0.74, 0.68)
    img[floor & ~tiles] = (0.62, 0.58, 0.52)
    return img.astype(np.float32)


def build_demo_asset(texture_size: int = 512, background_size: int = 512) -> DemoAsset:
    """Build the demo creature (watertight textured Mesh, 17-joint Skeleton, background)."""
    mesh_gl = _body().to_mesh()
    verts = np.asarray(mesh_gl.vert_properties, np.float64)[:, :3]
    faces = np.asarray(mesh_gl.tri_verts, np.int64)
    uvs, uv_faces = _cylindrical_uvs(verts, faces)
    mesh = Mesh.create(verts, faces, uvs=uvs, uv_faces=uv_faces, texture=demo_texture(texture_size))
    names = [n for n, _, _ in DEMO_JOINTS]
    parents = [-1 if p is None else names.index(p) for _, p, _ in DEMO_JOINTS]
    skeleton = Skeleton.create(names, parents, positions=[p for _, _, p in DEMO_JOINTS])
    return DemoAsset(mesh, skeleton, demo_background(background_size))
