"""The editor's controller: holds the current ``EditorState`` and turns UI events into it.

``EditorApp.dispatch(event, *args)`` runs a pure event function (``editor/events.py``); when the
document changed it applies and renders the new document, and keeps the old state (with the
error shown) if that fails. Views subscribe with ``on_change`` and redraw from the state and the
preview. No viser code here, so the controller is testable without a browser.
"""

from __future__ import annotations

import threading
from dataclasses import replace
from typing import Callable, List, Optional

from sculptjax.editor.events import report_error
from sculptjax.editor.export import export_document
from sculptjax.editor.preview import Preview, preview
from sculptjax.editor.state import EditorState
from sculptjax.errors import SculptError

__all__ = ["EditorApp", "warm_up"]


def warm_up(state: EditorState, size: int, previous: Optional[Preview] = None) -> None:
    """Compile the pose path once (a zero rotation of the first joint) so the first edit is quick."""
    if state.doc.skeleton is None:
        return
    from sculptjax.editor.events import set_joint_rotation

    posed = set_joint_rotation(state, state.doc.skeleton.names[0], [0.0, 0.0, 0.0])
    if posed.error is None:
        try:
            preview(posed, size, previous=previous)
        except SculptError:
            pass  # the real edit will report it


class EditorApp:
    """The one mutable cell of the editor: ``state`` and its ``current`` preview."""

    def __init__(self, state: EditorState, out_dir, size: int = 512):
        self._lock = threading.RLock()
        self.size = size
        self.out_dir = out_dir
        self.state = state
        self.current: Preview = preview(state, size)
        warm_up(state, size, self.current)
        self.renders = 1
        self._views: List[Callable[[EditorState, Preview, bool], None]] = []

    def on_change(self, view: Callable[[EditorState, Preview, bool], None]) -> None:
        """Call ``view(state, preview, doc_changed)`` after every event."""
        self._views.append(view)

    def dispatch(self, event: Callable[..., EditorState], *args, **kwargs) -> EditorState:
        with self._lock:
            old = self.state
            new = event(old, *args, **kwargs)
            changed = new.doc is not old.doc
            if changed:
                try:
                    self.current = preview(new, self.size, previous=self.current)
                    self.renders += 1
                except SculptError as e:
                    new = replace(old, error=" ".join(str(e).split()))
                    changed = False
            self.state = new
            for view in self._views:
                view(new, self.current, changed)
            return new

    def export(self) -> Optional[dict]:
        """Write the document under ``out_dir``; an error goes to ``state.error``."""
        with self._lock:
            try:
                files = export_document(self.state, self.out_dir)
            except SculptError as e:
                self.dispatch(report_error, str(e))
                return None
            self.dispatch(report_error, None)
            return files
