"""Gizmos of the 3-D view (viser transform controls) and what a release of each one does.

viser reports a gizmo's drag as events with ``phase`` "start" (grab), "update" (each move) and
"end" (release), ``event.target`` being the gizmo. What a drag acts on (the joint and its posed
frame, the handle region) is taken at "start", so a selection that changes during the drag does
not redirect it; the edit (and its render) runs once, at "end". The callbacks are ``async`` so
viser runs them in order on its event loop; they only copy numbers and hand the edit to one
worker thread (``EditWorker``), which applies releases in the order they came. The numbers are
copied (``np.array``): viser updates a handle's pose arrays in place.
"""

from __future__ import annotations

import concurrent.futures
import sys
import traceback
from typing import Callable, Optional

import numpy as np

from sculptjax.editor import events as ev
from sculptjax.editor import scene_view
from sculptjax.editor.app import EditorApp
from sculptjax.editor.preview import Preview
from sculptjax.editor.state import EditorState

__all__ = ["EditWorker", "JointGizmo", "HandleGizmo", "PointGizmo"]


class EditWorker:
    """One thread that runs ``fn(*args)`` jobs in submission order; an unexpected exception is
    printed and shown in the status line instead of vanishing in a pool."""

    def __init__(self, app: EditorApp):
        self.app = app
        self.pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="sculptjax-edit")

    def submit(self, fn: Callable, *args) -> concurrent.futures.Future:
        return self.pool.submit(self._run, fn, *args)

    def _run(self, fn: Callable, *args) -> None:
        try:
            fn(*args)
        except Exception as e:  # a bug, not a user error (those come back as state.error)
            traceback.print_exc(file=sys.stderr)
            self.app.dispatch(ev.report_error, f"internal error in a gizmo release: {type(e).__name__}: {e}")


class JointGizmo:
    """Rotation rings at the selected joint's posed frame; a release poses that joint."""

    def __init__(self, server, app: EditorApp, joint_widget, worker: EditWorker):
        self.server, self.app, self.joint, self.worker = server, app, joint_widget, worker
        self.frame: Optional[tuple] = None  # (joint name, 3x3 posed rotation, position) of the rings
        self.grab: Optional[tuple] = None  # self.frame when the drag started; None between drags
        self.dragged = None  # the last orientation the browser reported during the drag
        self.handle = None

    def place(self, state: EditorState, pv: Preview) -> None:
        """Follow the selected joint (not while a drag is under way: the rings stay in the hand)."""
        sk = pv.result.skeleton
        name = self.joint.value
        if sk is None or name not in sk.names:
            return
        G = np.asarray(sk.rest_transforms, np.float64)[sk.index(name)]
        self.frame = (name, G[:3, :3], G[:3, 3])
        if self.handle is None:
            self.handle = self.server.scene.add_transform_controls(
                "/joint_gizmo", scale=0.15, disable_axes=True, disable_sliders=True, depth_test=False)
            self.handle.on_update(self._on_update)
        if self.grab is None:
            self._show()

    def _show(self) -> None:
        _, R, p = self.frame
        self.handle.position = tuple(float(x) for x in p)
        self.handle.wxyz = scene_view.rotation_wxyz(R)

    async def _on_update(self, event) -> None:
        if event.phase == "start":
            self.grab, self.dragged = self.frame, np.array(event.target.wxyz, np.float64)
        elif event.phase == "update":
            self.dragged = np.array(event.target.wxyz, np.float64)
        elif self.grab is not None:  # "end"
            grab, wxyz, self.grab = self.grab, self.dragged, None
            if self.frame is not grab:  # the selection changed meanwhile: the rings go there
                self._show()
            self.worker.submit(self.release, grab[:2], wxyz)

    def release(self, grab: tuple, wxyz) -> None:
        """Pose ``grab = (joint, R0)`` so its frame turns from R0 to the quaternion ``wxyz``."""
        name, R0 = grab
        R = scene_view.wxyz_rotation(wxyz)
        if np.allclose(R, R0, atol=1e-6):
            return
        self.app.dispatch(ev.rotate_joint_by_gizmo, name, R0, R)


class HandleGizmo:
    """A translation gizmo at the ARAP handle region; a release drags that region there."""

    def __init__(self, server, app: EditorApp, worker: EditWorker):
        self.server, self.app, self.worker = server, app, worker
        self.handle, self.region, self.grab, self.dragged = None, None, None, None

    def place(self, state: EditorState) -> None:
        h = state.selection.handle
        if h is None:
            if self.handle is not None and self.grab is None:
                self.handle.visible = False
            self.region = None
            return
        if self.handle is None:
            self.handle = self.server.scene.add_transform_controls(
                "/handle_gizmo", scale=0.2, disable_rotations=True, depth_test=False)
            self.handle.on_update(self._on_update)
        if self.region != h:
            self.region = h
            if self.grab is None:
                self.handle.position = tuple(float(x) for x in h["near"])
        self.handle.visible = True

    async def _on_update(self, event) -> None:
        if event.phase == "start":
            self.grab, self.dragged = self.region, np.array(event.target.position, np.float64)
        elif event.phase == "update":
            self.dragged = np.array(event.target.position, np.float64)
        elif self.grab is not None:  # "end"
            grab, position, self.grab = self.grab, self.dragged, None
            if self.region is not None and self.region != grab:
                self.handle.position = tuple(float(x) for x in self.region["near"])
            self.worker.submit(self.release, grab, position)

    def release(self, region: dict, position) -> None:
        """Drag ``region`` (the handle when the drag began) so its centre lands at ``position``."""
        by = np.asarray(position, np.float64) - np.asarray(region["near"], np.float64)
        if np.linalg.norm(by) > 1e-9:
            self.app.dispatch(ev.drag_handle_by, by, handle=region)


class PointGizmo:
    """A translation gizmo tied to a vector widget (a mold's or a new object's place): moving one
    moves the other; the edit itself runs from the panel's button with the exact numbers."""

    def __init__(self, server, name: str, widget):
        self.widget = widget
        self.handle = server.scene.add_transform_controls(name, scale=0.12, disable_rotations=True,
                                                          depth_test=False, position=tuple(widget.value))
        self.handle.on_update(self._gizmo_moved)
        widget.on_update(self._widget_moved)

    def move_to(self, point) -> None:
        """Put both the gizmo and the widget at ``point`` (a click on the surface)."""
        p = tuple(float(x) for x in point)
        self.handle.position = p
        self.widget.value = p

    async def _gizmo_moved(self, event) -> None:
        self.widget.value = tuple(float(x) for x in event.target.position)

    def _widget_moved(self, event) -> None:
        if event.client is not None:  # typed by the user; the server's own sets move the gizmo itself
            self.handle.position = tuple(float(x) for x in self.widget.value)
