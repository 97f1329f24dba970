"""Draw a preview into a viser scene: textured mesh, skeleton, photo-camera frustum, ground grid.

This module only maps values to viser calls; it holds no editor state.
"""

from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from sculptjax.core.camera import Camera
from sculptjax.core.skeleton import Skeleton
from sculptjax.io.meshes import mesh_to_trimesh

__all__ = ["draw_mesh", "draw_skeleton", "draw_frustum", "draw_grid", "rotation_wxyz", "wxyz_rotation"]

JOINT_COLOUR = (60, 140, 255)
SELECTED_COLOUR = (255, 200, 0)
BONE_COLOUR = (40, 90, 220)


def rotation_wxyz(R) -> np.ndarray:
    """A 3x3 rotation as a (w, x, y, z) quaternion, viser's convention."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(R, np.float64)).as_quat()
    return np.array([w, x, y, z])


def wxyz_rotation(wxyz) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    w, x, y, z = np.asarray(wxyz, np.float64)
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def draw_mesh(server, mesh, on_click: Optional[Callable] = None):
    """The edited mesh (all objects merged, textured) as the clickable node /mesh."""
    handle = server.scene.add_mesh_trimesh("/mesh", mesh_to_trimesh(mesh))
    if on_click is not None:
        handle.on_click(on_click)
    return handle


def draw_skeleton(server, skeleton: Optional[Skeleton], selected: Optional[str],
                  on_click: Optional[Callable] = None, radius: float = 0.018) -> None:
    """Joints as spheres (/skeleton/NAME, the selected one highlighted), bones as line segments."""
    server.scene.remove_by_name("/skeleton")
    if skeleton is None:
        return
    P = np.asarray(skeleton.positions, np.float64)
    for j, name in enumerate(skeleton.names):
        h = server.scene.add_icosphere(f"/skeleton/{name}", radius=radius,
                                       color=SELECTED_COLOUR if name == selected else JOINT_COLOUR,
                                       position=tuple(P[j]))
        if on_click is not None:
            h.on_click(lambda event, name=name: on_click(name))
    bones = [(P[p], P[j]) for j, p in enumerate(skeleton.parents) if p >= 0]
    if bones:
        server.scene.add_line_segments("/skeleton/bones", np.asarray(bones, np.float32), colors=BONE_COLOUR,
                                       thickness=3.0, thickness_units="screen")


def draw_frustum(server, camera: Camera) -> None:
    """The photo camera (viser frustums follow OpenCV axes: +z forward, +y down)."""
    _, R, _ = camera.to_opencv()
    c2w = np.asarray(R, np.float64).T
    server.scene.add_camera_frustum("/photo_camera", fov=float(np.radians(float(camera.fovy))),
                                    aspect=camera.width / camera.height, scale=0.35, color=(230, 60, 60),
                                    wxyz=rotation_wxyz(c2w), position=tuple(np.asarray(camera.position, np.float64)))


def draw_grid(server, ground_z: float) -> None:
    server.scene.add_grid("/ground", width=4.0, height=4.0, plane="xy", cell_size=0.1, section_size=0.5,
                          position=(0.0, 0.0, float(ground_z)))
