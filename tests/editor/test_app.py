"""The controller without a browser: every document change re-renders the panel; a spec that
fails (to parse or to apply) shows its error with the line and keeps the state."""

import numpy as np
import pytest
import trimesh

from sculptjax.editor import EditorApp, append_edit, initial_state, load_edit_text, rig, set_drag_handle, undo
from sculptjax.editor.events import drag_handle_by
from sculptjax.io.meshes import trimesh_to_mesh


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    mesh = trimesh_to_mesh(trimesh.creation.icosphere(subdivisions=2, radius=0.4))
    return EditorApp(initial_state(mesh, source="ball"), tmp_path_factory.mktemp("out"), size=16)


def test_changes_rerender_and_bad_specs_keep_state(app):
    seen = []
    app.on_change(lambda state, pv, changed: seen.append(changed))
    panel0, renders0 = app.current.panel.copy(), app.renders
    app.dispatch(append_edit, {"op": "translate", "by": [0.0, 0.15, 0.0]})
    assert app.renders == renders0 + 1 and seen[-1] and not np.array_equal(app.current.panel, panel0)
    doc = app.state.doc
    app.dispatch(load_edit_text, "edits:\n  - {op: translate, by: [0, 0, 1]}\n  - {op: warp}\n", "in.yaml")
    assert "in.yaml:3" in app.state.error and app.state.doc is doc and app.renders == renders0 + 1
    app.dispatch(set_drag_handle, [5.0, 5.0, 5.0], 0.01)  # far from the surface: apply_edits refuses
    app.dispatch(drag_handle_by, [0.0, 0.0, 0.1])
    assert "no vertex lies within" in app.state.error and app.state.doc is doc and not seen[-1]
    app.dispatch(undo)
    assert app.state.doc.edits == () and app.renders == renders0 + 2
    np.testing.assert_array_equal(app.current.panel, panel0)


def test_export_without_skeleton_writes_only_the_spec(app):
    files = app.export()
    assert set(files) == {"edit"} and app.state.error is None
    assert sorted(p.name for p in app.out_dir.iterdir()) == ["edit.yaml"]


def test_rig_button_needs_a_closed_mesh_and_reports_errors(app):
    from sculptjax.errors import InputError

    def failing(mesh):
        raise InputError("the mesh is not closed")
    s = rig(app.state, failing)
    assert s.error == "the mesh is not closed" and s.doc is app.state.doc


def test_auto_rig_on_demo_creature_gives_poseable_joints(demo_inputs):
    from sculptjax.deform import auto_rig
    from sculptjax.editor import set_joint_rotation

    s = initial_state(demo_inputs.mesh, None)
    s = rig(s, lambda mesh: auto_rig(mesh, "humanoid"))
    assert s.error is None and "left_shoulder" in s.doc.skeleton.names
    s = set_joint_rotation(s, "left_shoulder", [60.0, 0.0, 0.0])
    assert s.error is None and s.doc.edits[-1]["joint"] == "left_shoulder"
