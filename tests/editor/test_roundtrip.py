"""Round trip: the editor's export, applied by `sculptjax edit`, gives the preview's vertices."""

import numpy as np
import pytest
import yaml

from sculptjax.cli import main
from sculptjax.editor import (add_fixed_region, add_primitive, drag_handle_by, export_document, initial_state,
                              load_edit_text, preview, preview_vertices, rotate_object, scale_object,
                              set_drag_handle, set_joint_rotation, spec_text)
from sculptjax.io import load_mesh


@pytest.fixture(scope="module")
def edited(demo_inputs):
    s = initial_state(demo_inputs.mesh, demo_inputs.skeleton, source="demo")
    s = set_joint_rotation(s, "left_shoulder", [70.0, 0.0, 0.0])
    s = set_joint_rotation(s, "left_elbow", [45.0, 0.0, 12.5])
    s = rotate_object(s, "z", 17.25, frame="camera")
    s = scale_object(s, 1.1)
    s = set_drag_handle(s, [0.0, 0.0, 0.64], 0.06)
    s = add_fixed_region(s, [0.05, 0.1, -0.6], 0.08)
    s = drag_handle_by(s, [0.0, 0.12, -0.03], max_iters=3)
    s = add_primitive(s, "sphere", 0.12, [0.25, 0.32, -0.45], color=[0.9, 0.5, 0.1])
    assert s.error is None, s.error
    return s


@pytest.fixture(scope="module")
def pv(edited):
    return preview(edited, size=32)


def test_export_applied_by_edit_command_matches_preview(edited, pv, demo_inputs, same_points, tmp_path, capsys):
    files = export_document(edited, tmp_path / "export")
    spec = yaml.safe_load(open(files["edit"]))
    assert [e["op"] for e in spec["edits"]] == ["pose", "pose", "rotate", "scale", "drag", "add"]
    assert spec["edits"][1] == {"op": "pose", "joint": "left_elbow", "rotate_deg": [45.0, 0.0, 12.5]}
    rc = main(["edit", str(demo_inputs.mesh_path), files["edit"], "--skeleton", files["skeleton"],
               "--out", str(tmp_path / "edit"), "--size", "32"])
    assert rc == 0, capsys.readouterr().err
    out = np.asarray(load_mesh(tmp_path / "edit" / "edited.glb").vertices, np.float64)
    same_points(out, preview_vertices(pv).astype(np.float64), 1e-5)
    main_object = np.asarray(pv.result.objects[0].world_mesh().vertices, np.float64)
    rest = np.asarray(demo_inputs.mesh.vertices, np.float64)
    assert main_object.shape == rest.shape  # pose, rotate, scale and drag keep the vertices
    moved = np.linalg.norm(main_object - rest, axis=1)  # vertex by vertex
    assert moved.max() > 0.05 and np.median(moved) > 1e-3  # the edits did something, everywhere


def test_loading_the_export_reproduces_state_and_preview(edited, pv, demo_inputs):
    fresh = initial_state(demo_inputs.mesh, demo_inputs.skeleton)
    back = load_edit_text(fresh, spec_text(edited.doc), "edit.yaml")
    assert back.error is None and back.doc.edits == edited.doc.edits
    np.testing.assert_array_equal(preview_vertices(preview(back, 32, with_render=False)), preview_vertices(pv))


def test_preview_panel_shows_rgb_and_control_depth(pv):
    assert pv.panel.shape == (32, 64, 3) and pv.panel.dtype == np.uint8
    np.testing.assert_array_equal(pv.panel[:, :32], np.round(np.clip(np.asarray(pv.render.rgb), 0, 1) * 255))
    depth = pv.panel[:, 32:]
    assert (depth[..., 0] == depth[..., 2]).all() and depth.max() > 100 and depth.min() == 0
