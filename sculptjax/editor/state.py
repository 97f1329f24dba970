"""The editor's state: a pure value (mesh, skeleton, edit list, selection, undo/redo).

Notation: the *document* is what an export writes and undo restores (skeleton, edit list,
camera); the *selection* and the last error are view state that undo does not touch. An edit is
one edit-spec operation as a plain mapping ``{"op": NAME, ...}`` (``sculptjax/deform/edit_spec.py``),
so the document's edit list is the spec that ``sculptjax edit`` reads, entry for entry.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, Mapping, Optional, Tuple

import yaml

from sculptjax.core.mesh import Mesh
from sculptjax.core.skeleton import Skeleton
from sculptjax.deform.edit_spec import EditSpec, parse_edit_spec

__all__ = ["REFERENCE_CAMERA", "Document", "Selection", "EditorState", "initial_state", "spec_text",
           "document_spec", "plain"]

# The official reference view (elevation, azimuth, distance, fovy), as edit_spec.spec_camera.
REFERENCE_CAMERA: Dict[str, float] = {"elevation": 0.0, "azimuth": 0.0, "distance": 3.8, "fovy": 20.0}


def plain(value: Any) -> Any:
    """``value`` with numpy scalars/arrays and tuples turned into Python floats, ints and lists."""
    if hasattr(value, "tolist"):
        value = value.tolist()
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, float):
        return float(value)
    return value


@dataclass(frozen=True)
class Document:
    """What an export writes: the skeleton (None when not rigged), the edits, the photo camera."""

    skeleton: Optional[Skeleton]
    edits: Tuple[Dict[str, Any], ...] = ()
    camera: Tuple[Tuple[str, float], ...] = tuple(REFERENCE_CAMERA.items())

    @property
    def camera_dict(self) -> Dict[str, float]:
        return dict(self.camera)


@dataclass(frozen=True)
class Selection:
    """View state: the picked joint, the drag handle region and fixed regions ({near, radius})."""

    joint: Optional[str] = None
    handle: Optional[Dict[str, Any]] = None
    fixed: Tuple[Dict[str, Any], ...] = ()
    drag_index: Optional[int] = None  # the edit that the handle gizmo currently writes


@dataclass(frozen=True)
class EditorState:
    """The whole editor: the input mesh (never changed), the document, undo/redo, view state."""

    mesh: Mesh
    doc: Document
    undo: Tuple[Document, ...] = ()
    redo: Tuple[Document, ...] = ()
    selection: Selection = field(default_factory=Selection)
    error: Optional[str] = None
    source: str = "<editor>"


def initial_state(mesh: Mesh, skeleton: Optional[Skeleton] = None, source: str = "<editor>") -> EditorState:
    """A fresh editor on ``mesh`` (with an optional skeleton), no edits, the reference camera."""
    return EditorState(mesh=mesh, doc=Document(skeleton=skeleton), source=source)


def spec_text(doc: Document, skeleton_file: Optional[str] = None) -> str:
    """The document's edit list as edit-spec YAML (floats written exactly, as repr)."""
    head = "# Written by `sculptjax editor`"
    if skeleton_file is not None:
        head += f"; apply with `sculptjax edit MESH THIS.yaml --skeleton {skeleton_file} --out DIR`"
    body = {"camera": plain(doc.camera_dict), "edits": [plain(e) for e in doc.edits]}
    return head + ".\n" + yaml.safe_dump(body, sort_keys=False, default_flow_style=None, width=100)


def document_spec(doc: Document, source: str = "edit list") -> EditSpec:
    """The document as a parsed EditSpec, the ops and camera ``load_edit_spec`` gives for its
    export; each op is located as ``source:i``, i its entry in the panel's edit list (from 0),
    so an error while applying names the entry, not a line of a file the user never saw."""
    from dataclasses import replace

    spec = parse_edit_spec(spec_text(doc), source=source, allow_empty=True)
    ops = tuple(replace(op, line=i, key_lines={}, source=source) for i, op in enumerate(spec.ops))
    return replace(spec, ops=ops)
