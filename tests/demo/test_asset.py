import numpy as np
import trimesh

from sculptjax.demo import build_demo_asset, reference_camera


def test_asset_is_watertight_rigged_and_deterministic():
    a = build_demo_asset(texture_size=128, background_size=64)
    b = build_demo_asset(texture_size=128, background_size=64)
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    np.testing.assert_array_equal(a.mesh.texture, b.mesh.texture)
    tm = trimesh.Trimesh(np.asarray(a.mesh.vertices), np.asarray(a.mesh.faces), process=False)
    assert tm.is_watertight and tm.is_winding_consistent and tm.volume > 0
    names = a.skeleton.names
    for j in ("spine", "head", "left_elbow", "right_elbow", "left_knee", "right_knee"):
        assert j in names
    assert a.skeleton.num_joints >= 8
    # Fits the reference view: the whole body projects inside the image.
    cam = reference_camera(256)
    px, depth = cam.project(a.mesh.vertices)
    assert np.all((np.asarray(px) > 0) & (np.asarray(px) < 256)) and np.all(np.asarray(depth) > 0)
    # Front and back differ in texture (pose and rotation visible).
    tex = np.asarray(a.mesh.texture)
    assert np.abs(tex[:, 64 - 8:64 + 8].mean((0, 1)) - tex[:, :8].mean((0, 1))).max() > 0.1
    assert a.background.shape == (64, 64, 3)
