"""render(): occlusion between objects, depth and control depth, shading, batching, gradients,
bad input; the `sculptjax render` command and the demo stage."""

from functools import reduce

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from sculptjax.core import Camera, Mesh, Scene, SceneObject, sample_spherical_cameras
from sculptjax.errors import InputError
from sculptjax.raster import RasterPlan, control_depth_map, render, render_precompute, write_render_outputs
from tests.conftest import assert_programs_agree
from tests.models.fast_compile import DEFAULT_COMPILE

RES = 48


def _sphere(radius=0.5, colour=(0.8, 0.4, 0.2)):
    m = trimesh.creation.icosphere(subdivisions=2, radius=radius)
    vc = np.tile(np.asarray(colour, np.float32), (len(m.vertices), 1))
    return Mesh.create(m.vertices, m.faces, vertex_colors=vc)


def _placed(mesh, t):
    return SceneObject(mesh, jnp.eye(4, dtype=jnp.float32).at[:3, 3].set(jnp.asarray(t, jnp.float32)))


CAM = Camera.from_spherical(0.0, 0.0, 3.0, 40.0, width=RES)

# (radius, colour, offset) of every one-sphere scene rendered from CAM in this module; all are
# icospheres of one subdivision, so they share vertex and face counts.
NEAR = (0.5, (1.0, 0.0, 0.0), (0.6, 0.2, 0.0))   # nearer the camera (on +x)
FAR = (0.6, (0.0, 0.0, 1.0), (-0.6, -0.1, 0.0))
CENTRED = (0.5, (0.8, 0.4, 0.2), (0.0, 0.0, 0.0))
OFFSET = (0.5, (0.8, 0.4, 0.2), (0.2, 0.1, 0.0))
TOP = (0.45, (1.0, 0.0, 0.0), (0.0, 0.5, 0.0))
BOTTOM = (0.45, (0.0, 1.0, 0.0), (0.0, -0.5, 0.0))
FRONT = (0.3, (0.0, 0.0, 1.0), (0.0, 0.0, 0.6))


def _ball(spec):
    radius, colour, offset = spec
    return _placed(_sphere(radius, colour), offset)


@pytest.fixture(scope="module")
def views():
    """Eight random views of the centred sphere (the batch test; their plan is in sphere_pre)."""
    cams, _ = sample_spherical_cameras(jax.random.PRNGKey(0), 8, distance_range=(2.5, 3.5),
                                       fovy_range=(35.0, 45.0), width=RES)
    return cams


@pytest.fixture(scope="module")
def sphere_pre(views):
    """One RenderPrecompute for every one-sphere scene of this module: its plan is measured over
    all of them and over the batch of views, so each option set of render compiles once for the
    whole module instead of once per scene."""
    pres = [render_precompute(Scene.create([_ball(s)], CAM))
            for s in (NEAR, FAR, CENTRED, OFFSET, TOP, BOTTOM, FRONT)]
    pres.append(render_precompute(Scene.create([_ball(CENTRED)], CAM), views))
    return pres[0]._replace(plan=reduce(RasterPlan.merge, [p.plan for p in pres]))


def _alone(spec, pre, **kw):
    """A one-sphere scene through the shared precompute (one compiled program per option set)."""
    return render(Scene.create([_ball(spec)], CAM), precomputed=pre, **kw)


def test_objects_occlude_each_other(sphere_pre):
    near, far = _ball(NEAR), _ball(FAR)
    both = render(Scene.create([far, near], CAM), antialias=False)
    a = _alone(NEAR, sphere_pre, antialias=False)
    b = _alone(FAR, sphere_pre, antialias=False)
    ma, mb = np.asarray(a.mask) > 0, np.asarray(b.mask) > 0
    assert (ma & mb).sum() > 20  # they overlap on screen
    np.testing.assert_array_equal(np.asarray(both.mask) > 0, ma | mb)
    da, db = np.asarray(a.depth), np.asarray(b.depth)
    expect = np.where(ma & mb, np.minimum(da, db), np.where(ma, da, db))
    # one scene of two objects and two scenes of one are other programs: depth agrees to float32
    # rounding of the plane setup; a wrong occlusion would differ by the spheres' gap (> 0.1)
    np.testing.assert_allclose(np.asarray(both.depth), expect, rtol=1e-5)
    rgb = np.asarray(both.rgb)
    assert np.all(rgb[ma, 0] > 0.5) and np.all(rgb[ma, 2] < 0.1)  # the near (red) sphere wins


def test_depth_is_camera_z_and_control_depth_is_normalised_inverse_depth(sphere_pre):
    # A square facing the camera at distance 3 - 0.25: depth is constant and exact.
    sq = Mesh.create(np.array([[0.25, -0.3, -0.3], [0.25, 0.3, -0.3], [0.25, 0.3, 0.3], [0.25, -0.3, 0.3]]),
                     np.array([[0, 1, 2], [0, 2, 3]]))
    r = render(Scene.create([sq], CAM), antialias=False, outputs=("mask", "depth"))
    m = np.asarray(r.mask) > 0
    assert m.sum() > 100
    np.testing.assert_allclose(np.asarray(r.depth)[m], 2.75, rtol=1e-6)
    assert np.all(np.asarray(r.depth)[~m] == 0)
    s = _alone(CENTRED, sphere_pre, antialias=False)
    d, mk = np.asarray(s.depth), np.asarray(s.mask) > 0
    inv = 1 / d[mk]
    np.testing.assert_allclose(np.asarray(s.control_depth)[mk], (inv - inv.min()) / (inv.max() - inv.min()),
                               rtol=1e-4, atol=1e-5)
    assert np.all(np.asarray(s.control_depth)[~mk] == 0)
    np.testing.assert_allclose(np.asarray(control_depth_map(s.depth, s.mask)), np.asarray(s.control_depth))
    n = np.asarray(s.normals)[mk]
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-5)
    assert np.mean(n[:, 0]) > 0.5  # normals face the camera on +x


def test_official_shading_is_ambient_plus_camera_light(sphere_pre):
    alb = _alone(CENTRED, sphere_pre, shading="albedo", antialias=False)
    off = _alone(CENTRED, sphere_pre, shading="official", antialias=False)
    m = np.asarray(alb.mask) > 0
    ratio = np.asarray(off.rgb)[m] / np.maximum(np.asarray(alb.rgb)[m], 1e-6)
    assert ratio.min() >= 0.1 - 1e-4 and ratio.max() <= 1 + 1e-5
    c = RES // 2
    np.testing.assert_allclose(np.asarray(off.rgb)[c, c], np.asarray(alb.rgb)[c, c], rtol=1e-4)  # n . l = 1
    assert ratio.min() < 0.6  # darker toward the rim


def test_batch_of_views_and_gradients(sphere_pre, views):
    obj = _ball(CENTRED)  # the object (and its static name) of the other one-sphere scenes
    mesh, sc = obj.mesh, Scene.create([obj], CAM)
    batch = render(sc, views, precomputed=sphere_pre)
    assert batch.rgb.shape == (8, RES, RES, 3) and batch.depth.shape == (8, RES, RES)
    one_cam = jax.tree_util.tree_map(lambda a: a[3], views)
    one = render(sc, one_cam, precomputed=sphere_pre)
    np.testing.assert_allclose(np.asarray(one.rgb), np.asarray(batch.rgb[3]), atol=1e-5)
    np.testing.assert_allclose(np.asarray(one.depth), np.asarray(batch.depth[3]), atol=1e-5)

    def loss(t):
        obj = _placed(mesh, t)
        # create() checks on the host; only the outputs the loss reads are differentiated
        r = render(Scene((obj,), CAM, None), CAM, precomputed=sphere_pre, outputs=("rgb", "depth"))
        return jnp.sum(r.rgb) + jnp.sum(r.depth)

    # jitted: one program for the gradient (an eager grad of the jitted render compiles two)
    g = jax.jit(jax.grad(loss))(jnp.zeros(3, jnp.float32))
    assert np.all(np.isfinite(np.asarray(g))) and float(jnp.abs(g).sum()) > 0


def test_render_bad_input():
    with pytest.raises(InputError, match="shading"):
        render(Scene.create([_sphere()], CAM), shading="phong")
    bad = _sphere().replace(texture=jnp.zeros((4, 4), jnp.float32))
    with pytest.raises(InputError, match="texture must be \\(H, W, C\\)"):
        render(Scene.create([bad], CAM))
    nan = _sphere().replace(vertices=_sphere().vertices.at[0, 0].set(jnp.nan))
    with pytest.raises(InputError, match="NaN"):
        render(Scene.create([nan], CAM))
    for outputs in ("rgb", (), ("rgb", "alpha")):
        with pytest.raises(InputError, match="outputs"):
            render(Scene.create([_sphere()], CAM), outputs=outputs)


@pytest.mark.default_xla  # bit for bit under the default pipeline (make test-slow); here to rounding
def test_selected_outputs_equal_the_full_render_and_the_rest_are_none(tmp_path, sphere_pre):
    scene = Scene.create([_ball(OFFSET)], CAM)
    cases = {"albedo": (("rgb", "mask", "depth"), ("control_depth",)),
             "official": (("normals", "rgb"),)}  # official shading needs the normals internally
    for shading, subsets in cases.items():
        full = render(scene, shading=shading, precomputed=sphere_pre)
        for outputs in subsets:
            part = render(scene, shading=shading, outputs=outputs, precomputed=sphere_pre)
            for name in full._fields:
                got = getattr(part, name)
                if name in outputs:
                    assert_programs_agree(got, getattr(full, name))
                else:
                    assert got is None, name
    with pytest.raises(InputError, match="control_depth"):
        write_render_outputs(render(scene, outputs=("rgb", "mask", "depth"), precomputed=sphere_pre), tmp_path)


def test_cli_render_writes_outputs(tmp_path):
    from sculptjax.cli import main
    from sculptjax.io.depth import load_depth_exr
    from sculptjax.io.images import load_image

    path = tmp_path / "ball.obj"
    trimesh.creation.icosphere(subdivisions=2, radius=0.5).export(path)
    out = tmp_path / "out"
    assert main(["render", str(path), "--size", "40", "--distance", "3", "--fovy", "30", "--out", str(out)]) == 0
    depth = load_depth_exr(out / "depth.exr")
    mask = load_image(out / "mask.png")[0][..., 0] > 0.5
    assert depth.shape == (40, 40) and mask.sum() > 100
    assert np.all(depth[mask] > 2.4) and np.all(depth[~mask] == 0)
    assert (out / "rgb.png").exists() and (out / "control_depth.png").exists()
    assert main(["render", str(tmp_path / "missing.obj"), "--out", str(out)]) == 2
    with pytest.raises(SystemExit) as e:  # an option out of range is argparse's one-line error
        main(["render", str(path), "--size", "0", "--out", str(out)])
    assert e.value.code == 2


def test_demo_stage_render(tmp_path):
    from sculptjax.demo import build_demo_asset
    from sculptjax.demo.context import DemoContext
    from sculptjax.demo.stage_render import run
    from sculptjax.io.images import load_image

    ctx = DemoContext(out=tmp_path, asset=build_demo_asset(texture_size=64, background_size=64), size=64,
                      quick=True)
    files = run(ctx)
    for k in ("render_rgb", "render_mask", "render_depth", "render_control_depth"):
        assert k in files
    mask = load_image(files["render_mask"])[0][..., 0] > 0.5
    rgb = load_image(files["render_rgb"])[0]
    assert 0.05 < mask.mean() < 0.6
    bg = np.asarray(ctx.asset.background)
    far = ~mask
    far[1:] &= ~mask[:-1]
    far[:-1] &= ~mask[1:]
    far[:, 1:] &= ~mask[:, :-1]
    far[:, :-1] &= ~mask[:, 1:]
    np.testing.assert_allclose(rgb[far], bg[far], atol=1.0 / 255)  # background shows around it


def test_each_textured_object_samples_its_own_texture(sphere_pre):
    def textured(spec):
        radius, colour, offset = spec
        m = trimesh.creation.icosphere(subdivisions=2, radius=radius)
        uv = np.random.default_rng(0).random((len(m.vertices), 2)).astype(np.float32)
        tex = np.broadcast_to(np.asarray(colour, np.float32), (4, 4, 3)).copy()
        return _placed(Mesh.create(m.vertices, m.faces, uvs=uv, uv_faces=m.faces, texture=tex), offset)
    objs = [textured(TOP), textured(BOTTOM), _ball(FRONT)]  # the last untextured, in front
    # Each object's own pixels: the mask of its geometry alone (a mask does not depend on the
    # colour source, so the vertex-coloured twin of a textured sphere gives it, through the
    # module's shared one-sphere program).
    alone = [np.asarray(_alone(spec, sphere_pre, antialias=False).mask) > 0 for spec in (TOP, BOTTOM, FRONT)]
    for n in (2, 3):  # all textured, and mixed with vertex colours
        r = render(Scene.create(objs[:n], CAM), antialias=False, outputs=("rgb", "mask"))
        rgb, hit = np.asarray(r.rgb), np.asarray(r.mask) > 0
        for a, colour in zip(alone[:n], np.eye(3)):
            own = a & hit & (np.abs(rgb - colour).sum(-1) < 1e-5)
            assert own.sum() > 0.5 * a.sum()
        assert np.all(np.isclose(rgb[hit][:, None], np.eye(3)[None], atol=1e-5).all(-1).any(-1))


def test_render_attributes_equal_interpolate_over_rasterize():
    """render's attribute planes give what rasterize + interpolate + texture give, values and
    gradients, also for homogeneous triangles (a floor through the eye plane, the sphere cut by
    the near plane)."""
    from sculptjax.raster import interpolate, rasterize, texture

    rng = np.random.default_rng(3)
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    floor_v = np.array([[-4, -4, -0.45], [4, -4, -0.45], [4, 4, -0.45], [-4, 4, -0.45]], np.float32)
    verts = np.concatenate([m.vertices, floor_v]).astype(np.float32)
    faces = np.concatenate([m.faces, len(m.vertices) + np.array([[0, 1, 2], [0, 2, 3]])]).astype(np.int32)
    uv = rng.random((len(verts), 2)).astype(np.float32)
    tex = rng.random((16, 16, 3)).astype(np.float32)
    mesh = Mesh.create(verts, faces, uvs=uv, uv_faces=faces, texture=tex)
    w = jnp.asarray(rng.random((RES, RES, 3)), jnp.float32)
    from sculptjax.raster.clip import triangle_setup

    cams = ((Camera.from_spherical(20.0, 30.0, 2.5, 40.0, width=RES), False),
            (Camera.from_spherical(5.0, 200.0, 0.52, 90.0, width=RES, near=0.1), True))
    both = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[c for c, _ in cams])
    pre = render_precompute(Scene.create([mesh], cams[0][0]), both)  # one plan: compiled once

    def ours(t, cam):
        r = render(Scene((_placed(mesh, t),), cam, None), cam, antialias=False, precomputed=pre)
        return r.rgb, r.depth, r.normals

    def reference(t, cam):
        v = jnp.asarray(verts) + t
        fr = rasterize(cam.to_clip(v), faces, RES, plan=pre.plan)
        depth = interpolate(-cam.to_view(v)[:, 2:3], fr, faces)[..., 0]
        rgb = texture(jnp.asarray(tex), interpolate(jnp.asarray(uv), fr, faces), filter="linear",
                      wrap="repeat")
        hit = (fr.tri_id >= 0)[..., None]
        return jnp.clip(jnp.where(hit, rgb, 0.0), 0, 1), depth, fr.tri_id

    def values_and_grad(f):
        # one jitted program per side, the camera an argument: both cameras reuse it; under jit
        # the host-side input checks must not touch traced values
        def weighted(t, cam):
            out = f(t, cam)  # one render per evaluation
            return jnp.sum(out[0] * w) + jnp.sum(out[1] * w[..., 0]), out
        # the default pipeline: the cheap one's rounding of the texture coordinates moves a
        # texel lookup of the random texture past the bound at single pixels
        return jax.jit(jax.grad(weighted, has_aux=True), compiler_options=DEFAULT_COMPILE)

    ours_grad, reference_grad = values_and_grad(ours), values_and_grad(reference)
    for cam, cut in cams:
        homogeneous = triangle_setup(cam.to_clip(jnp.asarray(verts)), jnp.asarray(faces), RES, RES).homogeneous
        assert bool(homogeneous.any())  # the floor reaches far off screen (or behind the eye)
        t0 = jnp.asarray([0.02, -0.01, 0.03], jnp.float32)
        (g, (rgb, depth, normals)), (g_ref, (rgb_ref, depth_ref, tri)) = ours_grad(t0, cam), reference_grad(t0, cam)
        hit = np.asarray(tri) >= 0
        assert hit.mean() > 0.3 and np.asarray(depth)[hit].min() >= float(cam.near)
        in_front = -cam.to_view(jnp.asarray(m.vertices, jnp.float32))[:, 2]
        assert bool((in_front < cam.near).any()) == cut  # the near plane cuts the sphere
        np.testing.assert_allclose(np.asarray(depth), np.asarray(depth_ref), rtol=2e-5, atol=1e-7)
        np.testing.assert_allclose(np.asarray(rgb), np.asarray(rgb_ref), atol=2e-4)
        assert np.all(np.isfinite(np.asarray(normals)))
        np.testing.assert_allclose(np.asarray(g), np.asarray(g_ref), rtol=1e-3, atol=1e-3 * float(jnp.abs(g_ref).max()))
