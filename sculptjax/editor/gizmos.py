"""Gizmos of the 3-D view (viser transform controls) and what a release of each one does.

viser reports every move of a gizmo but no release, so a gizmo that has not moved for
RELEASE_S seconds counts as released (``Debounce``); only then does an edit (and a render) run.
"""

from __future__ import annotations

import threading
from typing import Callable

import numpy as np

from sculptjax.editor import events as ev
from sculptjax.editor import scene_view
from sculptjax.editor.app import EditorApp
from sculptjax.editor.preview import Preview
from sculptjax.editor.state import EditorState

__all__ = ["RELEASE_S", "Debounce", "JointGizmo", "HandleGizmo", "PointGizmo"]

RELEASE_S = 0.4


class Debounce:
    """Run ``fn(value)`` once the stream of values has been quiet for RELEASE_S seconds."""

    def __init__(self, fn: Callable):
        self.fn, self.timer, self.lock = fn, None, threading.Lock()

    def __call__(self, value) -> None:
        with self.lock:
            if self.timer is not None:
                self.timer.cancel()
            self.timer = threading.Timer(RELEASE_S, self.fn, args=(value,))
            self.timer.daemon = True
            self.timer.start()


class JointGizmo:
    """Rotation rings at the selected joint's posed frame; a release poses the joint."""

    def __init__(self, server, app: EditorApp, joint_widget):
        self.server, self.app, self.joint, self.frame, self.handle = server, app, joint_widget, None, None
        self.release = Debounce(self._released)

    def place(self, state: EditorState, pv: Preview) -> None:
        sk = pv.result.skeleton
        name = self.joint.value
        if sk is None or name not in sk.names:
            return
        G = np.asarray(sk.rest_transforms, np.float64)[sk.index(name)]
        self.frame = (name, G[:3, :3])
        if self.handle is None:
            self.handle = self.server.scene.add_transform_controls(
                "/joint_gizmo", scale=0.15, disable_axes=True, disable_sliders=True, depth_test=False)
            self.handle.on_update(lambda h: self.release(h.wxyz))
        self.handle.position = tuple(G[:3, 3])
        self.handle.wxyz = scene_view.rotation_wxyz(G[:3, :3])

    def _released(self, wxyz) -> None:
        name, R0 = self.frame
        if np.allclose(scene_view.wxyz_rotation(wxyz), R0, atol=1e-6):
            return
        self.app.dispatch(ev.rotate_joint_by_gizmo, name, R0, scene_view.wxyz_rotation(wxyz))


class HandleGizmo:
    """A translation gizmo at the ARAP handle region; a release drags the handle there."""

    def __init__(self, server, app: EditorApp):
        self.server, self.app, self.handle, self.centre = server, app, None, None
        self.release = Debounce(self._released)

    def place(self, state: EditorState) -> None:
        h = state.selection.handle
        if h is None:
            if self.handle is not None:
                self.handle.visible = False
            return
        if self.handle is None:
            self.handle = self.server.scene.add_transform_controls(
                "/handle_gizmo", scale=0.2, disable_rotations=True, depth_test=False)
            self.handle.on_update(lambda g: self.release(g.position))
        if self.centre is None or not np.allclose(self.centre, h["near"]):
            self.centre = np.asarray(h["near"], np.float64)
            self.handle.position = tuple(self.centre)
        self.handle.visible = True

    def _released(self, position) -> None:
        by = np.asarray(position, np.float64) - self.centre
        if np.linalg.norm(by) > 1e-9:
            self.app.dispatch(ev.drag_handle_by, by)


class PointGizmo:
    """A translation gizmo tied to a vector widget (a mold's or a new object's place): moving one
    moves the other; the edit itself runs from the panel's button with the exact numbers."""

    def __init__(self, server, name: str, widget):
        self.widget = widget
        self.handle = server.scene.add_transform_controls(name, scale=0.12, disable_rotations=True,
                                                          depth_test=False, position=tuple(widget.value))
        self.handle.on_update(lambda h: setattr(self.widget, "value", tuple(float(x) for x in h.position)))
        widget.on_update(self._widget_moved)

    def _widget_moved(self, event) -> None:
        if event.client is not None:
            self.handle.position = tuple(self.widget.value)
