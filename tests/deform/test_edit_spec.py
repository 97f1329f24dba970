"""Edit specs: parsing errors name the YAML line; ops apply exactly; the 42° rotation measured on a
render; the `sculptjax edit` command writes mesh + render + depth."""

import argparse

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from sculptjax.core import Camera, Mesh, Scene, Skeleton
from sculptjax.deform import apply_edits, parse_edit_spec, spec_camera
from sculptjax.errors import ConfigError


def _bar():
    """An elongated box (long along world y), centred at the origin, with a UV'd texture."""
    tm = trimesh.creation.box(extents=(0.2, 0.8, 0.16))
    v, f = trimesh.remesh.subdivide(tm.vertices, tm.faces)
    uv = np.stack([(v[:, 1] + 0.4) / 0.8, (v[:, 2] + 0.08) / 0.16], 1)
    tex = np.random.default_rng(0).uniform(0.3, 1, (8, 8, 3)).astype(np.float32)
    return Mesh.create(v, f, uvs=uv, uv_faces=f, texture=tex)


@pytest.mark.parametrize("text,line,match", [
    ("edits:\n  - {op: rotate, degrees: 42}\n  - {op: twist, degrees: 3}\n", 3, "unknown op 'twist'"),
    ("edits:\n  - op: rotate\n    degrees: .nan\n", 3, "finite"),
    ("edits:\n  - op: translate\n    by: [0, 1]\n", 3, "three numbers"),
    ("edits:\n  - op: rotate\n    degree: 4\n", 3, "unknown key 'degree'"),
    ("edits:\n  - {op: translate}\n", 2, "missing required key 'by'"),
    ("edits:\n  - {op: drag, handles: [1], by: [0, 0, .inf]}\n", 2, "finite"),
    ("camera: {elevation: 0}\nedit: []\n", 2, "unknown top-level key 'edit'"),
    ("edits:\n  - {op: rotate, degrees: [1\n", None, "invalid YAML"),
])
def test_parse_errors_name_the_line(text, line, match):
    with pytest.raises(ConfigError, match=match) as e:
        parse_edit_spec(text, "spec.yaml")
    if line is not None:
        assert str(e.value).startswith(f"spec.yaml:{line}:")


def test_apply_errors_name_the_line():
    mesh = _bar()
    sk = Skeleton.create(["root", "tip"], [-1, 0], positions=[[0, -0.3, 0], [0, 0.3, 0]])
    spec = parse_edit_spec("edits:\n  - {op: rotate, degrees: 5}\n  - {op: pose, joint: elbow, rotate_deg: [0, 0, 9]}\n", "s.yaml")
    with pytest.raises(ConfigError, match=r"^s.yaml:3: pose: unknown joint 'elbow'; this skeleton has root, tip"):
        apply_edits(spec, mesh, skeleton=sk)
    spec = parse_edit_spec("edits:\n  - op: drag\n    handles: [0, 99999]\n    by: [0, 0, 1]\n", "s.yaml")
    with pytest.raises(ConfigError, match=r"^s.yaml:3: drag: vertex 99999 is out of range"):
        apply_edits(spec, mesh)
    spec = parse_edit_spec("edits:\n  - {op: pose, joint: root, rotate_deg: [0, 0, 9]}\n", "s.yaml")
    with pytest.raises(ConfigError, match="needs a skeleton"):
        apply_edits(spec, mesh)
    spec = parse_edit_spec("edits:\n  - {op: add, mesh: nothing_here.obj}\n", "s.yaml")
    with pytest.raises(ConfigError, match=r"^s.yaml:2: add: 'nothing_here.obj' is neither"):
        apply_edits(spec, mesh)


def test_rigid_ops_exact_and_composition():
    mesh = _bar()
    spec = parse_edit_spec("""
edits:
  - {op: rotate, axis: z, degrees: 90}
  - {op: translate, by: [0, 0, 0.05]}
  - {op: scale, factor: 2.0}
  - {op: add, mesh: sphere, size: 0.1, transform: {translate: [0.5, 0, 0]}}
  - {op: translate, by: [0, 0.1, 0], target: last}
""", "s.yaml")
    res = apply_edits(spec, mesh)
    assert len(res.objects) == 2
    w = np.asarray(res.objects[0].world_mesh().vertices)
    v = np.asarray(mesh.vertices)
    expect = 2.0 * np.stack([-v[:, 1], v[:, 0], v[:, 2]], 1) + [0, 0, 0.05]
    np.testing.assert_allclose(w, expect, atol=1e-5)
    ball = np.asarray(res.objects[1].world_mesh().vertices)
    np.testing.assert_allclose(ball.mean(0), [0.5, 0.1, 0.0], atol=1e-3)
    merged = res.mesh
    assert merged.num_vertices == mesh.num_vertices + len(ball) and merged.texture is not None


def _principal_angle(mask):
    ii, jj = np.nonzero(mask > 0.5)
    x, y = jj - jj.mean(), -(ii - ii.mean())  # y up
    return 0.5 * np.degrees(np.arctan2(2 * np.mean(x * y), np.mean(x * x) - np.mean(y * y)))


ROTATION_VIEWS = [("camera", 0.0), ("world", 90.0)]


def _rotation_camera(elevation):
    return Camera.from_spherical(elevation, 0.0, 3.8, 20.0, width=256)


@pytest.fixture(scope="module")
def rotation_precompute():
    """One render plan of the bar measured over both views of the rotation test: the renders
    before and after the rotation, in either view, then run one compiled program (a plan only
    sizes the rasterizer's triangle lists, and a triangle that exceeds one spills into the next)."""
    from sculptjax.raster.render import render_precompute

    cams = [_rotation_camera(e) for _, e in ROTATION_VIEWS]
    both = jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *cams)
    return render_precompute(Scene.create([_bar()], cams[0]), both, headroom=2.0)


@jax.jit
def _project_from_centre(cam, before, after):
    """Pixel offsets of the vertices from the principal point, before and after the edit (one
    compiled program: the projection op by op would compile a tiny one per primitive)."""
    c = jnp.stack([cam.cx, cam.cy])
    return cam.project(before)[0] - c, cam.project(after)[0] - c


@pytest.mark.parametrize("frame,elevation", ROTATION_VIEWS)
def test_42_degree_rotation_measured_on_the_render(frame, elevation, rotation_precompute):
    """About the camera's viewing axis (or world z seen from straight above) through the centroid,
    the rotation is an exact image rotation: measure it on the silhouette and on landmarks."""
    from sculptjax.raster.render import render

    mesh = _bar()
    cam = _rotation_camera(elevation)
    spec = parse_edit_spec(f"edits:\n  - {{op: rotate, axis: z, frame: {frame}, degrees: 42}}\n", "s.yaml")
    res = apply_edits(spec, mesh, camera=cam)
    # only the silhouette is measured: the renders compute the mask alone; the bar before the
    # edit is the edited object at the identity (the object's name is part of the program)
    unmoved = res.objects[0].replace(mesh=mesh, transform=jnp.eye(4, dtype=jnp.float32))

    def mask(objects):
        return np.asarray(render(Scene.create(objects, cam), outputs=("mask",), precomputed=rotation_precompute).mask)

    before, after = mask([unmoved]), mask(res.objects)
    a0, a1 = _principal_angle(before), _principal_angle(after)
    err = ((a1 - a0 - 42.0 + 90.0) % 180.0) - 90.0  # an axis angle is defined modulo 180
    assert abs(err) < 0.5, (a0, a1)
    # projected landmarks: every vertex turns by exactly 42 degrees about the principal point
    p0, p1 = _project_from_centre(cam, mesh.vertices, res.objects[0].world_mesh().vertices)
    d0, d1 = np.asarray(p0), np.asarray(p1)
    far = np.linalg.norm(d0, axis=1) > 10
    ang = np.degrees(np.arctan2(-d1[far, 1], d1[far, 0]) - np.arctan2(-d0[far, 1], d0[far, 0]))
    np.testing.assert_allclose((ang + 180) % 360 - 180, 42.0, atol=1e-2)


def test_edit_command_writes_mesh_render_and_depth(tmp_path):
    from sculptjax.commands import edit as cmd
    from sculptjax.io.depth import load_depth_exr
    from sculptjax.io.meshes import load_mesh, save_mesh

    save_mesh(_bar(), tmp_path / "bar.obj")
    (tmp_path / "e.yaml").write_text("camera: {elevation: 10}\nedits:\n  - {op: rotate, degrees: 30}\n"
                                     "  - {op: add, mesh: box, size: 0.05, transform: {translate: [0, 0.5, 0]}}\n")
    args = argparse.Namespace(mesh=str(tmp_path / "bar.obj"), spec=str(tmp_path / "e.yaml"),
                              out=str(tmp_path / "out"), skeleton=None, size=64, background=None)
    assert cmd.run(args) == 0
    out = tmp_path / "out"
    for name in ("rgb.png", "mask.png", "depth.exr", "control_depth.png", "edited.obj", "edited.glb", "edit_log.txt"):
        assert (out / name).is_file(), name
    depth = np.asarray(load_depth_exr(out / "depth.exr"))
    assert depth.shape == (64, 64) and depth.max() > 3.0 and depth[0, 0] == 0.0
    back = load_mesh(out / "edited.obj")
    assert back.num_faces == _bar().num_faces + 12
    assert spec_camera(parse_edit_spec("camera: {elevation: 10}\nedits: [{op: scale, factor: 1}]\n"), 64).height == 64
