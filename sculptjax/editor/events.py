"""Pure functions of UI events: ``event(state, ...) -> state``.

Each event returns a new ``EditorState``; document changes go through ``commit`` (undoable).
A user error (unknown joint, bad YAML, an impossible skeleton edit) never raises here: it comes
back as ``state.error`` with the document untouched, so the panel can show it and nothing is lost.
"""

from __future__ import annotations

import functools
import math
from dataclasses import replace
from typing import Any, Callable, Dict, Optional, Sequence

import numpy as np

from sculptjax.core.skeleton import Skeleton
from sculptjax.deform.edit_spec import parse_edit_spec
from sculptjax.editor import skeleton_edit
from sculptjax.editor.state import REFERENCE_CAMERA, Document, EditorState, Selection, document_spec, plain
from sculptjax.errors import InputError, SculptError

__all__ = ["report_error", "commit", "undo", "redo", "select_joint", "set_joint_rotation", "joint_rotation",
           "rotate_joint_by_gizmo", "append_edit", "remove_edit", "set_camera", "set_skeleton",
           "edit_skeleton", "set_drag_handle", "add_fixed_region", "clear_drag_regions", "drag_handle_by",
           "load_edit_text", "load_edit_file", "rotate_object", "translate_object", "scale_object", "carve_mold",
           "add_primitive", "rig"]


def _user_errors(fn: Callable) -> Callable:
    """Turn a SculptError of ``fn`` into ``state.error`` (state otherwise unchanged)."""
    @functools.wraps(fn)
    def wrapped(state: EditorState, *args, **kwargs) -> EditorState:
        try:
            out = fn(state, *args, **kwargs)
        except SculptError as e:
            return replace(state, error=" ".join(str(e).split()))
        return out
    return wrapped


def report_error(state: EditorState, message: Optional[str]) -> EditorState:
    """Show ``message`` (one line) as the panel's error; None clears it."""
    return replace(state, error=None if message is None else " ".join(str(message).split()))


def commit(state: EditorState, doc: Document) -> EditorState:
    """Make ``doc`` the document; the old one goes on the undo stack and redo is cleared."""
    document_spec(doc)  # every committed document is a valid spec
    return replace(state, doc=doc, undo=state.undo + (state.doc,), redo=(), error=None)


def undo(state: EditorState) -> EditorState:
    if not state.undo:
        return replace(state, error="nothing to undo")
    return replace(state, doc=state.undo[-1], undo=state.undo[:-1], redo=(state.doc,) + state.redo,
                   selection=replace(state.selection, drag_index=None), error=None)


def redo(state: EditorState) -> EditorState:
    if not state.redo:
        return replace(state, error="nothing to redo")
    return replace(state, doc=state.redo[0], undo=state.undo + (state.doc,), redo=state.redo[1:],
                   selection=replace(state.selection, drag_index=None), error=None)


def _vec3(value, what: str) -> list:
    v = plain(value)
    if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) and math.isfinite(x) for x in v)):
        raise InputError(f"{what} must be three finite numbers, got {value!r}")
    return [float(x) for x in v]


def _skeleton(state: EditorState) -> Skeleton:
    if state.doc.skeleton is None:
        raise InputError("this mesh has no skeleton: press 'auto-rig' or start with --skeleton FILE.json")
    return state.doc.skeleton


@_user_errors
def select_joint(state: EditorState, name: Optional[str]) -> EditorState:
    if name is not None:
        _skeleton(state).index(name)
    return replace(state, selection=replace(state.selection, joint=name), error=None)


def _trailing_pose_block(edits: Sequence[Dict[str, Any]]) -> int:
    """Index where the final run of pose edits starts (len(edits) when the last edit is no pose)."""
    i = len(edits)
    while i > 0 and edits[i - 1]["op"] == "pose":
        i -= 1
    return i


def joint_rotation(doc: Document, joint: str) -> list:
    """The Euler XYZ degrees the trailing pose block gives ``joint`` (zeros when unposed)."""
    from scipy.spatial.transform import Rotation

    start = _trailing_pose_block(doc.edits)
    mine = [e for e in doc.edits[start:] if e["joint"] == joint]
    if len(mine) == 1:
        return list(mine[0]["rotate_deg"])
    R = Rotation.identity()
    for e in mine:  # later ops act after earlier ones, as in apply_edits
        R = Rotation.from_euler("xyz", e["rotate_deg"], degrees=True) * R
    return R.as_euler("xyz", degrees=True).tolist()


@_user_errors
def set_joint_rotation(state: EditorState, joint: str, rotate_deg) -> EditorState:
    """Pose ``joint`` at Euler XYZ degrees (joint rest frame): one pose edit per joint in the
    trailing block of pose edits, replaced in place, else appended."""
    _skeleton(state).index(joint)
    deg = _vec3(rotate_deg, "rotate_deg")
    edits = list(state.doc.edits)
    start = _trailing_pose_block(edits)
    mine = [i for i in range(start, len(edits)) if edits[i]["joint"] == joint]
    new = {**(edits[mine[0]] if mine else {"op": "pose", "joint": joint}), "rotate_deg": deg}
    if mine:
        edits[mine[0]] = new
        edits = [e for i, e in enumerate(edits) if i not in mine[1:]]
    else:
        edits.append(new)
    state = replace(state, selection=replace(state.selection, joint=joint))
    return commit(state, replace(state.doc, edits=tuple(edits)))


def rotate_joint_by_gizmo(state: EditorState, joint: str, posed_rotation, gizmo_rotation) -> EditorState:
    """Pose from a rotation gizmo: it started at the joint's posed world frame ``posed_rotation``
    (3x3) and now shows ``gizmo_rotation``; FK's G_j = P·Rot_j gives Rot_new = Rot·G^T·R_gizmo."""
    from scipy.spatial.transform import Rotation

    if state.doc.skeleton is None or joint not in state.doc.skeleton.names:
        return set_joint_rotation(state, joint, [0.0, 0.0, 0.0])
    current = Rotation.from_euler("xyz", joint_rotation(state.doc, joint), degrees=True).as_matrix()
    rot = current @ np.asarray(posed_rotation, np.float64).T @ np.asarray(gizmo_rotation, np.float64)
    return set_joint_rotation(state, joint, Rotation.from_matrix(rot).as_euler("xyz", degrees=True))


@_user_errors
def append_edit(state: EditorState, edit: Dict[str, Any]) -> EditorState:
    """Append one edit-spec operation (validated as the spec parser would)."""
    edit = plain(dict(edit))
    if edit.get("op") == "pose":
        _skeleton(state).index(edit.get("joint"))
    return commit(state, replace(state.doc, edits=state.doc.edits + (edit,)))


@_user_errors
def remove_edit(state: EditorState, index: int) -> EditorState:
    n = len(state.doc.edits)
    if not 0 <= index < n:
        raise InputError(f"edit {index} does not exist; the list has edits 0..{n - 1}")
    edits = state.doc.edits[:index] + state.doc.edits[index + 1:]
    return commit(replace(state, selection=replace(state.selection, drag_index=None)),
                  replace(state.doc, edits=edits))


@_user_errors
def set_camera(state: EditorState, **camera: float) -> EditorState:
    """Change the photo camera (elevation, azimuth, distance, fovy)."""
    unknown = set(camera) - set(REFERENCE_CAMERA)
    if unknown:
        raise InputError(f"unknown camera field(s) {sorted(unknown)}; use {sorted(REFERENCE_CAMERA)}")
    cam = {**state.doc.camera_dict, **{k: float(v) for k, v in camera.items()}}
    return commit(state, replace(state.doc, camera=tuple(cam.items())))


def _drop_vanished_joints(edits, skeleton: Optional[Skeleton]):
    names = set(skeleton.names) if skeleton is not None else set()
    return tuple(e for e in edits if e["op"] != "pose" or e["joint"] in names)


@_user_errors
def set_skeleton(state: EditorState, skeleton: Optional[Skeleton]) -> EditorState:
    """Replace the skeleton (e.g. by the automatic rig); pose edits of joints it lacks are dropped."""
    doc = replace(state.doc, skeleton=skeleton, edits=_drop_vanished_joints(state.doc.edits, skeleton))
    joint = state.selection.joint if skeleton is not None and state.selection.joint in skeleton.names else None
    return commit(replace(state, selection=replace(state.selection, joint=joint)), doc)


def rig(state: EditorState, rig_fn: Callable) -> EditorState:
    """Rig the input mesh with ``rig_fn(mesh) -> Skeleton`` (the automatic rig)."""
    try:
        sk = rig_fn(state.mesh)
    except SculptError as e:
        return replace(state, error=" ".join(str(e).split()))
    return set_skeleton(state, sk)


@_user_errors
def edit_skeleton(state: EditorState, edit: str, *args, **kwargs) -> EditorState:
    """Apply ``skeleton_edit.NAME(skeleton, ...)`` (move_joint, add_joint, delete_joint,
    reparent_joint, mirror_joints) and commit the result."""
    if edit not in ("move_joint", "add_joint", "delete_joint", "reparent_joint", "mirror_joints"):
        raise InputError(f"unknown skeleton edit {edit!r}")
    sk = state.doc.skeleton if edit == "add_joint" else _skeleton(state)
    return set_skeleton(state, getattr(skeleton_edit, edit)(sk, *args, **kwargs))


def _region(centre, radius) -> Dict[str, Any]:
    r = float(radius)
    if not (math.isfinite(r) and r > 0):
        raise InputError(f"region radius must be a positive number, got {radius!r}")
    return {"near": _vec3(centre, "region centre"), "radius": r}


@_user_errors
def set_drag_handle(state: EditorState, centre, radius: float) -> EditorState:
    """Pick the ARAP handle region (the next handle move starts a new drag edit)."""
    sel = replace(state.selection, handle=_region(centre, radius), drag_index=None)
    return replace(state, selection=sel, error=None)


@_user_errors
def add_fixed_region(state: EditorState, centre, radius: float) -> EditorState:
    sel = replace(state.selection, fixed=state.selection.fixed + (_region(centre, radius),), drag_index=None)
    return replace(state, selection=sel, error=None)


def clear_drag_regions(state: EditorState) -> EditorState:
    return replace(state, selection=Selection(joint=state.selection.joint), error=None)


@_user_errors
def drag_handle_by(state: EditorState, by, max_iters: int = 10, handle: Optional[Dict[str, Any]] = None) -> EditorState:
    """Move the handle region by ``by`` (ARAP drag): rewrites the drag edit this handle made last,
    or appends one. ``handle``: the region the drag was started on (a gizmo's), refused if the
    selection has changed since."""
    sel = state.selection
    if sel.handle is None:
        raise InputError("pick a handle region first (click the surface in 'drag' mode)")
    if handle is not None and plain(handle) != sel.handle:
        raise InputError("the handle region changed while the gizmo was dragged; drag it again")
    edit = {"op": "drag", "handles": sel.handle, "by": _vec3(by, "drag offset"), "max_iters": int(max_iters)}
    if sel.fixed:
        edit["fixed"] = list(sel.fixed)
    edits = list(state.doc.edits)
    i = sel.drag_index
    if i is not None and i < len(edits) and edits[i]["op"] == "drag" and edits[i]["handles"] == sel.handle:
        edits[i] = edit
    else:
        i = len(edits)
        edits.append(edit)
    return commit(replace(state, selection=replace(sel, drag_index=i)), replace(state.doc, edits=tuple(edits)))


def _absolute_files(edit: Dict[str, Any], base_dir) -> Dict[str, Any]:
    """A spec's file names (``add`` meshes, ``carve`` molds) made absolute against its folder, so
    the exported spec finds them from any folder."""
    from pathlib import Path

    from sculptjax.deform.carve import MOLDS
    from sculptjax.deform.compose import PRIMITIVES

    key, builtin = {"add": ("mesh", PRIMITIVES), "carve": ("mold", MOLDS)}.get(edit["op"], (None, ()))
    if base_dir is None or key is None or edit[key] in builtin or Path(edit[key]).is_absolute():
        return edit
    return {**edit, key: str((Path(base_dir) / edit[key]).resolve())}


@_user_errors
def load_edit_text(state: EditorState, text: str, source: str = "<edit spec>", base_dir=None) -> EditorState:
    """Replace the edit list (and camera) by an edit-spec YAML; errors carry ``source:line``.
    File names inside it are relative to ``base_dir`` (the spec's folder)."""
    spec = parse_edit_spec(text, source=source, allow_empty=True)
    sk = state.doc.skeleton
    for op in spec.ops:
        if op.op == "pose":
            if sk is None:
                raise op.error("a pose edit needs a skeleton: auto-rig first or start with --skeleton", "joint")
            if op.params["joint"] not in sk.names:
                raise op.error(f"unknown joint {op.params['joint']!r}; this skeleton has {', '.join(sk.names)}",
                               "joint")
    edits = tuple(_absolute_files(plain({"op": op.op, **op.params}), base_dir) for op in spec.ops)
    camera = {**REFERENCE_CAMERA, **spec.camera}
    state = replace(state, selection=replace(state.selection, drag_index=None))
    return commit(state, replace(state.doc, edits=edits, camera=tuple(camera.items())))


@_user_errors
def load_edit_file(state: EditorState, text: str, source: str, base_dir=None, roots=None) -> EditorState:
    """``load_edit_text``, then the spec applied as written (errors name ``source:line``); with
    ``roots`` (the panel's path rule), every file the spec names must lie under them."""
    from sculptjax.editor.paths import check_edit_files
    from sculptjax.editor.preview import check_spec_applies

    new = load_edit_text(state, text, source, base_dir=base_dir)
    if new.error is not None:
        return new
    if roots is not None:
        check_edit_files(new.doc.edits, roots)
    check_spec_applies(state, text, source, base_dir)
    return new


def rotate_object(state: EditorState, axis, degrees: float, frame: str = "world", target="main") -> EditorState:
    axis = axis if isinstance(axis, str) else plain(axis)
    return append_edit(state, {"op": "rotate", "axis": axis, "degrees": float(degrees), "frame": frame,
                               "target": target})


def translate_object(state: EditorState, by, frame: str = "world", target="main") -> EditorState:
    return append_edit(state, {"op": "translate", "by": plain(by), "frame": frame, "target": target})


def scale_object(state: EditorState, factor, target="main") -> EditorState:
    return append_edit(state, {"op": "scale", "factor": plain(factor), "target": target})


def carve_mold(state: EditorState, mold: str, at, size: float, depth: float, axis="camera",
               rotate_deg: float = 0.0) -> EditorState:
    return append_edit(state, {"op": "carve", "mold": mold, "at": plain(at), "size": float(size),
                               "depth": float(depth), "axis": axis if isinstance(axis, str) else plain(axis),
                               "rotate_deg": float(rotate_deg)})


def add_primitive(state: EditorState, mesh: str, size: float, translate, rotate_deg=(0.0, 0.0, 0.0),
                  scale: float = 1.0, color=(0.8, 0.3, 0.2)) -> EditorState:
    return append_edit(state, {"op": "add", "mesh": mesh, "size": float(size), "color": plain(color),
                               "transform": {"translate": plain(translate), "rotate_deg": plain(rotate_deg),
                                             "scale": float(scale)}})
