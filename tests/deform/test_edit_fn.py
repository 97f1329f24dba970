"""Edit specs as functions of their numbers: the params pytree, agreement with ``apply_edits``, no
recompilation when the numbers change, vmap over a sweep, and gradients of a vertex loss and of
an antialiased render loss against central finite differences, for every op with traced numbers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from jax.flatten_util import ravel_pytree

from sculptjax.core import Camera, Mesh, Scene, Skeleton
from sculptjax.deform import apply_edits, build_edit_program, edit_params, make_edit_fn, parse_edit_spec
from sculptjax.errors import ConfigError, InputError
from sculptjax.raster import render, render_precompute

RES = 32
CAM = Camera.from_spherical(20.0, 30.0, 2.6, 35.0, width=RES)


def _block():
    """A textured box, 0.3 x 0.8 x 0.4, 386 vertices, long along world y."""
    tm = trimesh.creation.box(extents=(0.3, 0.8, 0.4))
    v, f = tm.vertices, tm.faces
    for _ in range(3):
        v, f = trimesh.remesh.subdivide(v, f)
    uv = np.stack([(v[:, 1] + 0.4) / 0.8, (v[:, 2] + 0.2) / 0.4], 1)
    tex = np.random.default_rng(0).uniform(0.2, 1, (8, 8, 3)).astype(np.float32)
    return Mesh.create(v, f, uvs=uv, uv_faces=f, texture=tex)


MESH = _block()
SKELETON = Skeleton.create(["root", "mid", "tip"], [-1, 0, 1], positions=[[0, -0.4, 0], [0, 0, 0], [0, 0.4, 0]])


def _spec(*ops):
    return parse_edit_spec("edits:\n" + "".join(f"  - {o}\n" for o in ops), "t.yaml")


DRAG = ("{op: drag, handles: {near: [0, 0.4, 0], radius: 0.2}, by: [0.02, 0, 0.06], "
        "fixed: {near: [0, -0.4, 0], radius: 0.2}, max_iters: 300, tol: 0.0000001}")
# one spec per op with traced numbers (rigid ops also in the camera frame and about the centroid)
CASES = {
    "pose": ["{op: pose, joint: mid, rotate_deg: [10, 5, 25]}", "{op: pose, joint: tip, rotate_deg: [0, 0, -10]}"],
    "rotate": ["{op: translate, by: [0.02, 0.05, 0], frame: camera}",
               "{op: rotate, axis: z, degrees: 20, frame: camera}",
               "{op: rotate, axis: [0.3, 0.2, 1.0], degrees: -15, center: [0.01, 0.02, 0.0]}"],
    "scale": ["{op: scale, factor: 1.1}", "{op: scale, factor: [1.1, 0.9, 1.2], center: [0, 0.1, 0]}"],
    "drag": [DRAG],
    "cage": ["{op: cage, move: [{vertex: 0, by: [0.05, 0, 0]}, {vertex: 3, by: [0, 0.02, 0.03]}]}"],
    "lattice": ["{op: lattice, resolution: [2, 1, 2], move: [{index: [2, 1, 2], by: [0.03, 0, 0.05]},"
                " {index: [0, 0, 1], by: [0, 0.04, 0]}]}"],
    # a drag after a pose: its ARAP rest shape is the posed mesh (arap_data_at), differentiated too
    "pose_drag_rotate": ["{op: pose, joint: mid, rotate_deg: [0, 0, 20]}", DRAG, "{op: rotate, axis: x, degrees: 10}"],
    "add": ["{op: add, mesh: box, size: 0.1, "
            "transform: {translate: [0.25, 0, 0.3], rotate_deg: [0, 10, 20], scale: 1.2}}"],
}


# image loss: positive weights, as the rasterizer's own silhouette-gradient test, so that the
# antialiasing's silhouette terms add up instead of cancelling; the render at the spec's numbers
# is subtracted, so that the float32 loss is small and keeps the digits a difference quotient needs
W_IMAGE = jnp.asarray(np.random.default_rng(1).uniform(0.5, 1.5, (RES, RES, 3)), jnp.float32)
ZERO_IMAGE = jnp.zeros((RES, RES, 3), jnp.float32)
_IMAGE_PROGRAMS = {}


def _float32(mesh: Mesh) -> Mesh:
    return mesh.replace(vertices=mesh.vertices.astype(jnp.float32))


def _image_loss(vertices, m: Mesh, ref, pre):
    """The weighted sum of (albedo render of ``m`` at ``vertices``) - ``ref``, and that render."""
    rgb = render(Scene.create([_float32(m.replace(vertices=vertices))], CAM), shading="albedo", precomputed=pre,
                 outputs=("rgb",)).rgb
    return jnp.sum(W_IMAGE * (rgb - ref)), rgb


def _image_program(mesh: Mesh):
    """(render precompute, terms) for meshes of this topology: ``terms(m, ref)`` is the image loss
    of ``m`` against ``ref``, its gradient in the vertices and the render, in float32. One program
    gives the values, the gradient and the reference render, compiled once per topology and shared
    by every op's test (the edit's own programs are the only per-op compiles)."""
    if mesh.num_faces not in _IMAGE_PROGRAMS:
        m32 = _float32(mesh)

        def terms(vertices, m, ref):
            (loss, rgb), grad = jax.value_and_grad(_image_loss, has_aux=True)(vertices, m, ref, pre)
            return loss, grad, rgb

        # planned and compiled with x64 off, so that the float64 drags call the float32 cases'
        # program: the render is float32 at either precision (float64 vertices are rounded first)
        with jax.enable_x64(False):
            pre = render_precompute(Scene.create([m32], CAM), headroom=2.0)
            compiled = jax.jit(terms).lower(m32.vertices, m32, ZERO_IMAGE).compile()

        def image_terms(m, ref):
            return compiled(m.vertices.astype(jnp.float32), _float32(m), ref)

        _IMAGE_PROGRAMS[mesh.num_faces] = (pre, image_terms)
    return _IMAGE_PROGRAMS[mesh.num_faces]


def _direction(unravel, flat):
    """A random direction: 1 degree on angles, 1 cm (of a 0.8 bar) on everything else."""
    d = np.random.default_rng(2).standard_normal(flat.shape[0])
    scale = jax.tree_util.tree_map_with_path(
        lambda p, x: jnp.full(x.shape, 1.0 if "deg" in jax.tree_util.keystr(p) else 0.01, jnp.float32),
        unravel(flat))
    return jnp.asarray(d, jnp.float32) * ravel_pytree(scale)[0]


# ARAP's implicit adjoint (GMRES) needs float64 to converge; the render stays float32
X64 = ("drag", "pose_drag_rotate")


@pytest.fixture
def precision(request):
    """float64 for the drags, globally (the ARAP host solve runs on a callback thread)."""
    x64 = request.node.callspec.params["name"] in X64
    jax.config.update("jax_enable_x64", x64)
    yield jnp.float64 if x64 else jnp.float32
    jax.config.update("jax_enable_x64", False)


@pytest.mark.parametrize("name", list(CASES))
def test_gradients_match_finite_differences(name, precision):
    """d/dt of a vertex loss and of a render loss along a direction of the op's params: the
    reverse-mode gradient (the edit's VJP of the losses' vertex gradients) against central
    differences of the forward programs."""
    spec = _spec(*CASES[name])
    mesh = MESH.replace(vertices=MESH.vertices.astype(precision))
    edit = make_edit_fn(spec, mesh, skeleton=SKELETON, camera=CAM)
    flat, unravel = ravel_pytree(edit_params(spec, dtype=precision))
    fwd = jax.jit(lambda x: edit(unravel(x)))
    vjp = jax.jit(lambda x, ct: jax.vjp(lambda y: edit(unravel(y)).vertices, x)[1](ct)[0])
    base = fwd(flat)
    pre, image_terms = _image_program(base)
    ref = image_terms(base, ZERO_IMAGE)[2]
    wv = jnp.asarray(np.random.default_rng(3).standard_normal(base.vertices.shape), precision)

    def losses(m):
        return np.array([float(jnp.sum(wv * m.vertices)), float(image_terms(m, ref)[0])])

    d = _direction(unravel, flat).astype(precision)
    cts = (wv, image_terms(base, ref)[1].astype(precision))
    g = np.array([float(jnp.dot(vjp(flat, ct), d)) for ct in cts])
    # 0.1 degree / 1 mm for the vertices; 100x less for the image, which is only piecewise smooth:
    # it jumps where a pixel centre crosses an edge the antialiasing does not cover (the pose's
    # loss within 0.1 degree of the spec's numbers, the drag's within 0.003 of its unit step)
    fd = [(losses(fwd(flat + h * d))[k] - losses(fwd(flat - h * d))[k]) / (2 * h) for k, h in ((0, 0.1), (1, 1e-3))]
    assert np.all(np.abs(fd) > 1e-3), fd  # the direction moves both losses
    np.testing.assert_allclose(g[0], fd[0], rtol=1e-2)
    # the image: as exact as the rasterizer's silhouette gradient (tests/raster/test_gradients.py)
    np.testing.assert_allclose(g[1], fd[1], rtol=0.1)
    if name == "rotate":  # jax.grad of the composed image loss is that VJP
        direct = jax.jit(jax.grad(lambda x: _image_loss(edit(unravel(x)).vertices, base, ref, pre)[0]))(flat)
        np.testing.assert_allclose(float(jnp.dot(direct, d)), g[1], rtol=1e-4)


SPEC_ALL = _spec("{op: pose, joint: mid, rotate_deg: [0, 0, 30]}", "{op: rotate, axis: z, degrees: 42}",
                 "{op: translate, by: [0, 0.1, 0]}", "{op: scale, factor: 1.2}", DRAG.replace("300", "20"),
                 CASES["lattice"][0], CASES["cage"][0], CASES["add"][0],
                 "{op: translate, by: [0, 0, 0.1], target: last}")


@pytest.fixture(scope="module")
def program_all():
    return build_edit_program(SPEC_ALL, MESH, skeleton=SKELETON, camera=CAM)


@pytest.fixture(scope="module")
def edit_fn_all():
    """``make_edit_fn`` of SPEC_ALL under one ``jax.jit``, shared by the tests that call it: they
    compile the same program."""
    return jax.jit(make_edit_fn(SPEC_ALL, MESH, skeleton=SKELETON, camera=CAM))


def test_params_pytree_has_the_spec_keys():
    p = edit_params(SPEC_ALL)
    assert len(p) == len(SPEC_ALL.ops)
    assert [sorted(d) for d in p] == [["rotate_deg"], ["degrees"], ["by"], ["factor"], ["by"], ["move"], ["move"],
                                      ["transform"], ["by"]]
    assert p[1]["degrees"].shape == () and p[1]["degrees"].dtype == jnp.float32 and float(p[1]["degrees"]) == 42.0
    assert [m["by"].shape for m in p[5]["move"]] == [(3,), (3,)]
    assert sorted(p[7]["transform"]) == ["rotate_deg", "scale", "translate"]
    np.testing.assert_allclose(np.asarray(p[7]["transform"]["scale"]), 1.2, rtol=1e-7)
    vec = edit_params(_spec("{op: rotate, axis: [0, 1, 1], degrees: 5, center: [0, 0, 1]}"))[0]
    assert sorted(vec) == ["axis", "center", "degrees"]


def test_function_at_the_spec_numbers_is_apply_edits(program_all, edit_fn_all):
    ref = apply_edits(SPEC_ALL, MESH, skeleton=SKELETON, camera=CAM)
    assert ref.log == program_all.reference.log and len(ref.log) == len(SPEC_ALL.ops) and len(ref.objects) == 2
    out = edit_fn_all(edit_params(SPEC_ALL))
    # jitted against eager float32 (and a 20-iteration ARAP that amplifies rounding differences)
    np.testing.assert_allclose(np.asarray(out.vertices), np.asarray(ref.mesh.vertices), atol=2e-4)
    np.testing.assert_array_equal(np.asarray(out.faces), np.asarray(ref.mesh.faces))
    sk = program_all.skeleton(edit_params(SPEC_ALL))
    np.testing.assert_allclose(np.asarray(sk.rest_transforms), np.asarray(ref.skeleton.rest_transforms), atol=1e-5)


def test_new_numbers_do_not_recompile_and_a_sweep_vmaps(program_all, edit_fn_all):
    p = edit_params(SPEC_ALL)
    fn = edit_fn_all
    outs = []
    for k, a in enumerate([42.0, 10.0, -30.0]):
        q = jax.tree_util.tree_map(lambda x: x * (1.0 + 0.1 * k), p)
        q = q[:1] + ({"degrees": jnp.float32(a)},) + q[2:]
        outs.append(np.asarray(fn(q).vertices))
    assert fn._cache_size() == 1
    assert np.abs(outs[0] - outs[1]).max() > 1e-2
    # eight rotations in one vmapped call equal eight calls (two float32 programs: the unconverged
    # 20-iteration ARAP amplifies their last-bit differences, as in the agreement test above)
    angles = jnp.linspace(0.0, 90.0, 8, dtype=jnp.float32)
    swept = jax.jit(jax.vmap(lambda a: program_all.mesh(p[:1] + ({"degrees": a},) + p[2:]).vertices))(angles)
    for i in (0, 5):
        one = fn(p[:1] + ({"degrees": angles[i]},) + p[2:]).vertices
        np.testing.assert_allclose(np.asarray(swept[i]), np.asarray(one), atol=2e-4)
    assert np.abs(np.asarray(swept[5] - swept[0])).max() > 0.1  # the sweep turns the mesh
    assert fn._cache_size() == 1


def test_params_of_another_structure_or_shape_are_refused(program_all):
    p = edit_params(SPEC_ALL)
    with pytest.raises(InputError, match="structure of edit_params"):
        program_all.mesh(p[:-1])
    bad = p[:2] + ({"by": jnp.zeros(2, jnp.float32)},) + p[3:]
    with pytest.raises(InputError, match=r"\[2\]\['by'\] must have shape \(3,\)"):
        program_all.mesh(bad)


def test_ops_up_to_a_carve_are_static():
    spec = _spec("{op: rotate, degrees: 10}",
                 "{op: carve, mold: sphere, at: [0.15, 0, 0], size: 0.1, depth: 0.1, axis: x}",
                 "{op: translate, by: [0, 0.1, 0]}")
    p = edit_params(spec)
    assert p[0] == {} and p[1] == {} and sorted(p[2]) == ["by"]
    ref = apply_edits(spec, MESH)
    assert ref.objects[0].mesh.num_faces != MESH.num_faces  # carved
    fn = make_edit_fn(spec, MESH)
    np.testing.assert_allclose(np.asarray(fn(p).vertices), np.asarray(ref.mesh.vertices), atol=1e-5)
    moved = fn(p[:2] + ({"by": jnp.array([0.0, 0.3, 0.0], jnp.float32)},))
    np.testing.assert_allclose(np.asarray(moved.vertices - fn(p).vertices), [[0.0, 0.2, 0.0]] * moved.num_vertices,
                               atol=1e-5)


def test_build_errors_name_the_spec_line():
    with pytest.raises(ConfigError, match=r"^t.yaml:3: cage: cage vertex 999 is out of range"):
        make_edit_fn(_spec("{op: scale, factor: 2}", "{op: cage, move: [{vertex: 999, by: [0, 0, 1]}]}"), MESH)
    with pytest.raises(ConfigError, match=r"^t.yaml:2: drag: no vertex lies within 0.01"):
        make_edit_fn(_spec("{op: drag, handles: {near: [5, 5, 5], radius: 0.01}, by: [0, 0, 1]}"), MESH)
