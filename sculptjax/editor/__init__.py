"""The browser editor: a pure editor state updated by pure event functions (``state``,
``events``, ``skeleton_edit``, ``picking``), its preview and export, and a thin viser layer
(``ui``, ``scene_view``) driven through ``app.EditorApp``. See docs/editor.md."""

from sculptjax.editor.app import EditorApp
from sculptjax.editor.events import (add_fixed_region, add_primitive, append_edit, carve_mold, clear_drag_regions,
                                     commit, drag_handle_by, edit_skeleton, joint_rotation, load_edit_file,
                                     load_edit_text, redo, remove_edit, report_error, rig, rotate_joint_by_gizmo,
                                     rotate_object, scale_object, select_joint, set_camera, set_drag_handle, set_joint_rotation,
                                     set_skeleton, translate_object, undo)
from sculptjax.editor.export import export_document
from sculptjax.editor.inputs import load_inputs
from sculptjax.editor.picking import interior_point, surface_point
from sculptjax.editor.preview import Preview, preview, preview_vertices
from sculptjax.editor.state import Document, EditorState, Selection, initial_state, spec_text

__all__ = ["EditorApp", "EditorState", "Document", "Selection", "initial_state", "spec_text", "Preview",
           "preview", "preview_vertices", "export_document", "load_inputs", "interior_point", "surface_point",
           "report_error", "commit", "undo", "redo", "select_joint", "set_joint_rotation", "joint_rotation",
           "rotate_joint_by_gizmo", "append_edit", "remove_edit", "set_camera", "set_skeleton", "rig",
           "edit_skeleton", "set_drag_handle", "add_fixed_region", "clear_drag_regions", "drag_handle_by",
           "load_edit_text", "load_edit_file", "rotate_object", "translate_object", "scale_object", "carve_mold",
           "add_primitive"]
