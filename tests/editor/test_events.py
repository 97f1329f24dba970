"""Pure editor events: undo/redo, pose edits, loading specs (errors with line numbers), skeleton
edits and surface picking. No browser, no rendering."""

import numpy as np
import pytest

from sculptjax.core import Skeleton
from sculptjax.editor import (add_fixed_region, append_edit, drag_handle_by, edit_skeleton, initial_state,
                              interior_point, joint_rotation, load_edit_text, redo, rotate_joint_by_gizmo,
                              set_drag_handle, set_joint_rotation, spec_text, surface_point, undo)
from sculptjax.editor.skeleton_edit import mirror_joints, reparent_joint
from sculptjax.errors import InputError


@pytest.fixture(scope="module")
def state(demo_inputs):
    return initial_state(demo_inputs.mesh, demo_inputs.skeleton, source="demo")


def test_pose_replaces_in_trailing_block_and_undo_redo_restore(state):
    s1 = set_joint_rotation(state, "left_shoulder", [70, 0, 0])
    s2 = set_joint_rotation(s1, "left_elbow", [45, 0, 0])
    s3 = set_joint_rotation(s2, "left_shoulder", [60, 5, 0])
    assert [e["joint"] for e in s3.doc.edits] == ["left_shoulder", "left_elbow"]
    assert s3.doc.edits[0]["rotate_deg"] == [60.0, 5.0, 0.0]
    assert undo(s3).doc == s2.doc and undo(undo(s3)).doc == s1.doc
    assert redo(undo(s3)).doc == s3.doc
    assert undo(state).error == "nothing to undo" and undo(state).doc == state.doc
    s4 = append_edit(s3, {"op": "rotate", "axis": "z", "degrees": 10.0})
    s5 = set_joint_rotation(s4, "left_shoulder", [1, 2, 3])  # after a rigid edit: a new pose block
    assert [e["op"] for e in s5.doc.edits] == ["pose", "pose", "rotate", "pose"]
    assert undo(s5).redo[0] == s5.doc and undo(s5).redo == (s5.doc,)


def test_unknown_joint_in_loaded_yaml_names_its_line_and_keeps_state(state):
    s1 = set_joint_rotation(state, "head", [0, 0, 30])
    text = "edits:\n  - {op: rotate, degrees: 5}\n  - {op: pose, joint: tail_tip, rotate_deg: [1, 2, 3]}\n"
    bad = load_edit_text(s1, text, "spec.yaml")
    assert bad.error is not None and "spec.yaml:3" in bad.error and "tail_tip" in bad.error
    assert bad.doc == s1.doc and bad.undo == s1.undo
    bad_op = load_edit_text(s1, "edits:\n  - {op: rotate, degrees: 5}\n  - {op: twist, by: 3}\n", "x.yaml")
    assert "x.yaml:3" in bad_op.error and "unknown op 'twist'" in bad_op.error and bad_op.doc == s1.doc


def test_export_text_loads_back_to_the_same_document(state):
    s = set_joint_rotation(state, "left_elbow", [12.345678901234, -0.1, 1e-7])
    s = append_edit(s, {"op": "translate", "by": [0.1, 0.2, 0.3], "frame": "camera"})
    s = set_drag_handle(s, [0.0, 0.0, 0.586], 0.06)
    s = add_fixed_region(s, [0.05, 0.1, -0.57], 0.08)
    s = drag_handle_by(s, [0.0, 0.1, 0.0])
    s = drag_handle_by(s, [0.0, 0.18, -0.04])  # the same handle rewrites its drag edit
    assert [e["op"] for e in s.doc.edits] == ["pose", "translate", "drag"]
    back = load_edit_text(initial_state(state.mesh, state.doc.skeleton), spec_text(s.doc))
    assert back.error is None and back.doc.edits == s.doc.edits and back.doc.camera == s.doc.camera


def test_gizmo_rotation_composes_with_the_current_pose(state):
    from scipy.spatial.transform import Rotation

    s = set_joint_rotation(state, "left_elbow", [30, 0, 0])
    G = Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_matrix()  # a posed world frame
    extra = Rotation.from_euler("z", 25, degrees=True).as_matrix()
    s2 = rotate_joint_by_gizmo(s, "left_elbow", G, G @ extra)  # turned 25 deg about its own z
    want = Rotation.from_euler("xyz", [30, 0, 0], degrees=True).as_matrix() @ extra
    got = Rotation.from_euler("xyz", joint_rotation(s2.doc, "left_elbow"), degrees=True).as_matrix()
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_skeleton_edits_keep_parents_first_and_drop_pose_of_deleted(state):
    s = set_joint_rotation(state, "left_elbow", [30, 0, 0])
    d = edit_skeleton(s, "delete_joint", "left_elbow")
    sk = d.doc.skeleton
    assert "left_elbow" not in sk.names and d.doc.edits == ()
    assert sk.parents[sk.index("left_wrist")] == sk.index("left_shoulder")
    a = edit_skeleton(d, "add_joint", "left_wrist", [0.0, 0.5, -0.1], name="left_finger")
    assert a.doc.skeleton.parents[a.doc.skeleton.index("left_finger")] == a.doc.skeleton.index("left_wrist")
    cyc = edit_skeleton(a, "reparent_joint", "left_shoulder", "left_finger")
    assert cyc.error is not None and "lies below" in cyc.error and cyc.doc == a.doc
    m = edit_skeleton(a, "mirror_joints", "left")
    msk = m.doc.skeleton
    assert msk.parents[msk.index("right_finger")] == msk.index("right_wrist")
    assert msk.names[:len(sk.names)] == a.doc.skeleton.names[:len(sk.names)]  # existing order kept
    np.testing.assert_allclose(np.asarray(msk.positions)[msk.index("right_finger")], [0.0, -0.5, -0.1], atol=1e-6)
    for j, p in enumerate(msk.parents):
        assert p < j


def test_reparent_reorders_and_mirror_reflects_frames():
    sk = Skeleton.create(["a", "left_b", "c"], [-1, 0, 0], positions=[[0, 0, 0], [0, 1, 0], [0, 0, 1]])
    r = reparent_joint(sk, "left_b", "c")  # c must now precede left_b
    assert r.names == ("a", "c", "left_b") and r.parents == (-1, 0, 1)
    rot = np.eye(4)
    rot[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    rest = np.stack([np.eye(4)] * 2)
    rest[1] = rot
    rest[1, :3, 3] = [0.2, 0.3, 0.4]
    m = mirror_joints(Skeleton.create(["root", "left_x"], [-1, 0], rest_transforms=rest))
    R = np.asarray(m.rest_transforms)[m.index("right_x")]
    np.testing.assert_allclose(R[:3, 3], [0.2, -0.3, 0.4], atol=1e-6)
    np.testing.assert_allclose(np.linalg.det(R[:3, :3]), 1.0, atol=1e-6)
    with pytest.raises(InputError, match="nothing to mirror"):
        mirror_joints(Skeleton.create(["a"], [-1], positions=[[0, 0, 0]]))


def test_click_adds_joint_midway_between_entry_and_exit():
    import trimesh

    box = trimesh.creation.box(extents=(1.0, 0.4, 2.0))
    o, d = np.array([5.0, 0.0, 0.3]), np.array([-1.0, 0.0, 0.0])
    np.testing.assert_allclose(surface_point(box.vertices, box.faces, o, d), [0.5, 0.0, 0.3], atol=1e-9)
    np.testing.assert_allclose(interior_point(box.vertices, box.faces, o, d), [0.0, 0.0, 0.3], atol=1e-9)
    tilted = np.array([-1.0, 0.03, 0.0])
    p = interior_point(box.vertices, box.faces, o, tilted)
    np.testing.assert_allclose(p[0], 0.0, atol=1e-9)  # the midpoint of the chord through the slab
    assert interior_point(box.vertices, box.faces, o, -d) is None


def test_camera_change_is_undoable_and_exported(state):
    from sculptjax.editor import set_camera

    s = set_camera(state, azimuth=30.0, fovy=25.0)
    assert s.doc.camera_dict == {"elevation": 0.0, "azimuth": 30.0, "distance": 3.8, "fovy": 25.0}
    assert "azimuth: 30.0" in spec_text(s.doc) and undo(s).doc.camera == state.doc.camera
    assert "unknown camera field" in set_camera(state, roll=3.0).error


def test_loaded_file_names_become_absolute(state, tmp_path):
    text = "edits:\n  - {op: add, mesh: parts/cup.obj, size: 0.1}\n  - {op: add, mesh: box}\n"
    s = load_edit_text(state, text, "spec.yaml", base_dir=tmp_path)
    assert s.doc.edits[0]["mesh"] == str((tmp_path / "parts" / "cup.obj").resolve())
    assert s.doc.edits[1]["mesh"] == "box"


def _moller_trumbore(V, F, o, d):
    """Reference: every face at once, float64 (the ray parameters t > 0, sorted)."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = b - a, c - a
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - a
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    v = (q @ d) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    return np.sort(t[ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)])


def test_embree_ray_hits_match_a_reference_ray_triangle_test(demo_inputs):
    from sculptjax.editor.picking import ray_hits

    V = np.asarray(demo_inputs.mesh.vertices, np.float64)
    F = np.asarray(demo_inputs.mesh.faces, np.int64)
    rng = np.random.default_rng(0)
    hits = 0
    for _ in range(40):
        o = rng.normal(size=3) * 0.3 + np.array([3.0, 0.0, 0.0]) * rng.choice([-1, 1])
        d = (rng.normal(size=3) * 0.25 + V.mean(0)) - o
        d /= np.linalg.norm(d)
        want = _moller_trumbore(V, F, o, d)
        got = ray_hits(V, F, o, d)
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, atol=1e-9)
        hits += want.size
    assert hits > 40  # most rays cross the creature


def test_export_is_one_output_set(state, tmp_path, monkeypatch):
    import sculptjax.editor.export as export
    from sculptjax.editor import export_document

    s = set_joint_rotation(state, "left_elbow", [10, 0, 0])
    out = tmp_path / "out"
    files = export_document(s, out)
    old = {n: (out / n).read_text() for n in ("edit.yaml", "skeleton.json")}
    assert set(files) == {"edit", "skeleton"}

    def failing(*args, **kwargs):
        raise InputError("disk full")
    monkeypatch.setattr(export, "spec_text", failing)  # fails after skeleton.json is staged
    moved = edit_skeleton(s, "move_joint", "left_elbow", [0.0, 0.3, 0.1])
    with pytest.raises(InputError, match="disk full"):
        export_document(moved, out)
    assert {n: (out / n).read_text() for n in ("edit.yaml", "skeleton.json")} == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no staging folder left either
