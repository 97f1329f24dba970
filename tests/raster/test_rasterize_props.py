"""Properties of rasterize: batching, vmap/grad, plan overflow, no re-compilation, culling, bad input."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from sculptjax.core import Camera, sample_spherical_cameras
from sculptjax.errors import InputError
from sculptjax.raster import MAX_RESOLUTION, RasterPlan, WINDOWS, interpolate, raster_plan, rasterize
from sculptjax.raster.rasterize import _rasterize_jit

RES = 64
# Tests share the sphere, RES and the plan of ``views``: the batched and the single-view rasterize
# programs each compile once for the module.


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(subdivisions=3)
    return jnp.asarray(m.vertices * 0.8, jnp.float32), jnp.asarray(m.faces, jnp.int32)


@pytest.fixture(scope="module")
def views(sphere):
    v, f = sphere
    cams, _ = sample_spherical_cameras(jax.random.PRNGKey(3), 8, distance_range=(3.0, 4.0),
                                       fovy_range=(25.0, 35.0), width=RES)
    pos = jax.vmap(lambda c: c.to_clip(v))(cams)
    return pos, raster_plan(pos, f, RES, headroom=2.0)


@partial(jax.jit, static_argnames=("plan",))
def _vmap_and_grads(pos, faces, attr, plan):
    """bary via vmap, the gradient of a loss over all views, and the per-view gradients via vmap:
    one program (eager grad would compile its forward, linearised and transposed parts apart).
    The vmapped bary is an auxiliary output of the per-view gradients' forward pass: the program
    holds the vmapped rasterizer once."""
    def loss(p):
        frags = rasterize(p, faces, RES, plan=plan)
        return jnp.sum(interpolate(attr, frags, faces) ** 2), frags.bary

    g = jax.grad(lambda p: loss(p)[0])(pos)
    gv, via_vmap = jax.vmap(jax.grad(loss, has_aux=True))(pos)  # one (V, 4) view per call
    return via_vmap, g, gv


def test_batch_of_8_views_equals_single_views(sphere, views):
    v, f = sphere
    pos, plan = views
    batch = rasterize(pos, f, RES, plan=plan)
    assert batch.tri_id.shape == (8, RES, RES) and batch.bary.shape == (8, RES, RES, 3)
    for k in (0, 5):
        one = rasterize(pos[k], f, RES, plan=plan)
        np.testing.assert_array_equal(np.asarray(one.tri_id), np.asarray(batch.tri_id[k]))
        np.testing.assert_allclose(np.asarray(one.bary), np.asarray(batch.bary[k]), atol=1e-6)
    hit = np.asarray(batch.tri_id) >= 0
    b = np.asarray(batch.bary)
    assert hit.mean() > 0.1
    np.testing.assert_allclose(b.sum(-1)[hit], 1.0, atol=1e-5)
    assert np.all(b[hit] >= -1e-5) and np.all(b[~hit] == 0)


def test_vmap_and_grad_compose(sphere, views):
    v, f = sphere
    pos, plan = views
    attr = jnp.asarray(np.random.default_rng(0).random((v.shape[0], 2)), jnp.float32)
    via_vmap, g, gv = _vmap_and_grads(pos, f, attr, plan)
    np.testing.assert_allclose(np.asarray(via_vmap), np.asarray(rasterize(pos, f, RES, plan=plan).bary),
                               atol=1e-6)
    assert g.shape == pos.shape and np.all(np.isfinite(np.asarray(g)))
    assert float(jnp.abs(g).sum()) > 0
    # the per-triangle gradients are sums in scatter order, which vmap and lax.map differ in
    np.testing.assert_allclose(np.asarray(gv), np.asarray(g), rtol=1e-4, atol=1e-5 * float(jnp.abs(g).max()))


def test_overflowing_plan_spills_and_stays_exact(sphere, views):
    v, f = sphere
    pos, plan = views
    tiny = RasterPlan((8,) * len(WINDOWS), big_chunk=16)  # far too small: most triangles spill
    a = rasterize(pos, f, RES, plan=plan)  # all views: the batched program of the other tests
    b = rasterize(pos, f, RES, plan=tiny)
    assert int(a.spilled.max()) == 0 and int(b.spilled.min()) > 100
    np.testing.assert_array_equal(np.asarray(a.tri_id), np.asarray(b.tri_id))
    np.testing.assert_allclose(np.asarray(a.zw), np.asarray(b.zw), atol=1e-6)


def _random_triangles(rng, trial):
    """Random overlapping triangles in clip space (every fifth set has vertices behind the eye)."""
    H, W = (int(x) for x in rng.choice([1, 3, 17, 64, 100, 257], 2))
    F = int(rng.integers(1, 400))
    scale = float(rng.choice([0.01, 0.1, 0.5, 3.0]))
    xy = (rng.uniform(-1.2, 1.2, (F, 1, 2)) + rng.normal(0, scale, (F, 3, 2))).reshape(3 * F, 2)
    w = rng.uniform(0.5, 2.0, (3 * F, 1)) if trial % 3 else np.ones((3 * F, 1))
    if trial % 5 == 0:
        w[rng.random(3 * F) < 0.05] *= -1
    z = rng.uniform(-1.1, 1.1, (3 * F, 1))
    pos = np.concatenate([xy * np.abs(w), z * np.abs(w), w], 1).astype(np.float32)
    return pos, np.arange(3 * F, dtype=np.int32).reshape(F, 3), (H, W)


def test_coverage_does_not_depend_on_the_path_a_triangle_takes():
    # With a plan of one triangle per level nearly every triangle spills to the full-screen
    # path, which must cover exactly the pixels the window levels cover (else a triangle's edge
    # pixels change with the plan). The fifth and eighth sets of this stream are ones where two
    # paths that evaluated the edge functions differently gave differing pixels; both paths
    # evaluate the same stepped edge functions.
    rng = np.random.default_rng(1)
    sets = [_random_triangles(rng, trial) for trial in range(8)]
    for trial in (4, 7):
        pos, faces, hw = sets[trial]
        a = rasterize(pos, faces, hw)
        b = rasterize(pos, faces, hw, plan=RasterPlan((1,) * len(WINDOWS), big_chunk=2))
        assert int(a.spilled) == 0 and int(b.spilled) > 0
        np.testing.assert_array_equal(np.asarray(a.tri_id), np.asarray(b.tri_id), err_msg=f"set {trial}")


def test_no_recompilation_when_camera_or_vertices_change(sphere, views):
    v, f = sphere
    pos, plan = views
    rasterize(pos, f, RES, plan=plan).tri_id.block_until_ready()
    n0 = _rasterize_jit._cache_size()
    for seed in range(3):
        cams, _ = sample_spherical_cameras(jax.random.PRNGKey(10 + seed), 8, distance_range=(3.2, 3.8),
                                           fovy_range=(28.0, 32.0), width=RES)
        vv = v + 0.01 * jax.random.normal(jax.random.PRNGKey(seed), v.shape)
        p = jax.vmap(lambda c: c.to_clip(vv))(cams)
        fr = rasterize(p, f, RES, plan=plan)
        fr.tri_id.block_until_ready()
    assert _rasterize_jit._cache_size() == n0


def test_backface_culling_and_winding(sphere, views):
    v, f = sphere
    plan = views[1]  # one plan for all four calls: two programs (culling on and off)
    cam = Camera.from_spherical(20.0, 40.0, 3.5, 30.0, width=RES)
    p = cam.to_clip(v)
    both = rasterize(p, f, RES, plan=plan)
    culled = rasterize(p, f, RES, plan=plan, cull_backfaces=True)
    np.testing.assert_array_equal(np.asarray(both.tri_id), np.asarray(culled.tri_id))
    # Reversed winding + culling keeps the far hemisphere's inside: same silhouette, deeper.
    flipped = rasterize(p, f[:, ::-1], RES, plan=plan, cull_backfaces=True)
    hit, hit_f = np.asarray(both.tri_id) >= 0, np.asarray(flipped.tri_id) >= 0
    assert np.mean(hit != hit_f) < 0.01
    common = hit & hit_f
    assert np.all(np.asarray(flipped.zw)[common] > np.asarray(both.zw)[common])
    unculled = rasterize(p, f[:, ::-1], RES, plan=plan)  # without culling the winding does not matter
    np.testing.assert_array_equal(np.asarray(unculled.tri_id), np.asarray(both.tri_id))


def test_degenerate_triangles_are_ignored(sphere, views):
    v, f = sphere
    plan = views[1]
    cam = Camera.from_spherical(0.0, 0.0, 3.5, 30.0, width=RES)
    extra = jnp.array([[0, 0, 0], [1, 1, 2], [5, 5, 5]], jnp.int32)  # zero-area faces
    base = rasterize(cam.to_clip(v), f, RES, plan=plan)
    more = rasterize(cam.to_clip(v), jnp.concatenate([f, extra]), RES, plan=plan)
    np.testing.assert_array_equal(np.asarray(base.tri_id), np.asarray(more.tri_id))
    assert np.all(np.isfinite(np.asarray(more.bary)))


def test_uv_space_rasterization_hits_every_texel_centre():
    # Unit square in UV as two triangles: every pixel is covered and uv = the pixel centre.
    uv = jnp.array([[0, 0], [1, 0], [1, 1], [0, 1]], jnp.float32)
    faces = jnp.array([[0, 1, 2], [0, 2, 3]], jnp.int32)
    from sculptjax.raster import uv_clip_positions

    fr = rasterize(uv_clip_positions(uv), faces, (16, 24))
    assert np.all(np.asarray(fr.tri_id) >= 0)
    got = np.asarray(interpolate(uv, fr, faces))
    j, i = np.meshgrid(np.arange(24) + 0.5, np.arange(16) + 0.5)
    np.testing.assert_allclose(got[..., 0], j / 24, atol=1e-6)
    np.testing.assert_allclose(got[..., 1], 1 - i / 16, atol=1e-6)


@pytest.mark.parametrize("bad, match", [
    (lambda v, f: (v, f.at[3, 1].set(10_000), RES), "faces\\[3\\]"),
    (lambda v, f: (v.at[7, 0].set(jnp.nan), f, RES), "pos_clip contains NaN"),
    (lambda v, f: (v.at[2, 3].set(jnp.inf), f, RES), "pos_clip contains NaN or inf"),
    (lambda v, f: (v, f, 0), "resolution"),
    (lambda v, f: (v, f, MAX_RESOLUTION + 1), "resolution"),
    (lambda v, f: (v, f, (32, 32, 3)), "resolution"),
    (lambda v, f: (v[:, :3], f, RES), "pos_clip must have shape"),
    (lambda v, f: (v, f[:, :2], RES), "faces must have shape"),
])
def test_bad_input_raises_before_compiling(sphere, bad, match):
    v, f = sphere
    cam = Camera.from_spherical(0.0, 0.0, 3.5, 30.0, width=RES)
    p, ff, res = bad(cam.to_clip(v), f)
    n0 = _rasterize_jit._cache_size()
    with pytest.raises(InputError, match=match):
        rasterize(p, ff, res)
    assert _rasterize_jit._cache_size() == n0


def test_depth_keys_order_as_depth_then_highest_id_and_decode_exactly():
    from sculptjax.raster.zbuffer import decode_keys, depth_keys
    rng = np.random.default_rng(0)
    F = 100_000
    zw = np.concatenate([rng.uniform(-1, 1, 400), [-1.0, -0.0, 0.0, 1.0, 1e-30, -1e-30]]).astype(np.float32)
    zw = np.concatenate([zw, zw[:50], [np.inf]]).astype(np.float32)  # repeated depths test ties
    ids = rng.integers(0, F, zw.shape[0]).astype(np.int32)
    with jax.enable_x64(True):
        keys = np.asarray(depth_keys(jnp.asarray(zw), jnp.asarray(ids), F))
        tid, z = (np.asarray(a) for a in decode_keys(jnp.asarray(keys), F))
    covered = np.isfinite(zw)
    np.testing.assert_array_equal(tid, np.where(covered, ids, -1))
    np.testing.assert_array_equal(z.view(np.int32)[covered], zw.view(np.int32)[covered])
    # integer order of keys == lexicographic (z/w, -id) order (-0.0 sorts just below +0.0)
    c = np.flatnonzero(covered)
    by_key = c[np.argsort(keys[c], kind="stable")]
    by_depth = c[np.lexsort((-ids[c], zw[c]))]
    assert np.all(np.diff(zw[by_key]) >= 0)
    np.testing.assert_array_equal(zw[by_key], zw[by_depth])
    same = np.diff(zw[by_key].view(np.int32)) == 0  # the same float, bit for bit
    assert np.all(ids[by_key][1:][same] <= ids[by_key][:-1][same])


@partial(jax.jit, static_argnames=("height", "width", "derivatives"))
def _setups(pos, faces, dpos, height, width, derivatives):
    """needs_homogeneous, the triangle setup with and without the homogeneous form as the
    rasterizer computes them and, with ``derivatives``, their derivatives along dpos and that of
    ``per_view_tables`` of the two (compiled: one program per set, where eager ops compile one by
    one for every new shape)."""
    from sculptjax.raster.clip import needs_homogeneous, per_view_tables, triangle_setup

    tables = lambda fs, p, hom: triangle_setup(p, fs, height, width, homogeneous=hom)
    both = lambda p: (tables(faces, p, True), tables(faces, p, False))
    if not derivatives:
        return (needs_homogeneous(pos),) + both(pos) + (None, None, None)
    (full, flat), (dfull, dflat) = jax.jvp(both, (pos,), (dpos,))
    dtables = jax.jvp(lambda p: per_view_tables(tables, p[None], faces), (pos,), (dpos,))[1]
    return needs_homogeneous(pos), full, flat, dfull, dflat, jax.tree_util.tree_map(lambda a: a[0], dtables)


def _float_fields(setup):
    return [(name, np.asarray(a)) for name, a in zip(setup._fields, setup) if np.asarray(a).dtype.kind == "f"]


def test_setup_without_homogeneous_form_is_the_same_when_no_vertex_needs_it():
    """Values equal bit for bit (in float64 on the differentiated trials); on three of the trials
    (one needing the homogeneous form) also the derivatives, to rounding: per_view_tables differentiates the homogeneous setup alone, and
    its derivative is that one's either way (a program each, so not on every trial). The
    derivatives are compared in float64, to a bound relative to the largest derivative of the
    setup: some are zero but for rounding (the edge functions' constant terms relative to the
    first corner are 1, 0, 0 whatever the positions)."""
    rng = np.random.default_rng(4)
    checked = needed = 0
    differentiated = []
    for trial in range(1, 9):  # trial 5: vertices behind the eye
        pos, faces, hw = _random_triangles(rng, trial)
        p = np.asarray(pos)
        dpos = rng.standard_normal(p.shape) * 1e-3 * np.abs(p).max()
        derivatives = trial in (1, 2, 5)
        with jax.enable_x64(derivatives):
            dtype = jnp.float64 if derivatives else jnp.float32
            need, full, flat, dfull, dflat, dtables = _setups(jnp.asarray(p, dtype), jnp.asarray(faces),
                                                              jnp.asarray(dpos, dtype), *hw, derivatives=derivatives)
        need = bool(need)
        assert need == bool(np.any(p[:, 3] <= 0) or np.any(np.abs(p[:, :2]) > 32 * p[:, 3:4]))
        needed += need
        if derivatives:
            differentiated.append(need)
            scale = max(np.abs(a).max() for _, a in _float_fields(dfull))
            assert scale > 0
            for (name, a), (_, b) in zip(_float_fields(dfull), _float_fields(dtables)):
                np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12 * scale, err_msg=name)
        if need:
            continue
        for name, a, b in zip(full._fields, full, flat):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
        if derivatives:
            for (name, a), (_, b) in zip(_float_fields(dfull), _float_fields(dflat)):
                np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12 * scale, err_msg=name)
        checked += 1
    assert checked >= 4 and needed >= 1 and sorted(set(differentiated)) == [False, True]


def test_prefix_counts_equal_cumsum():
    from sculptjax.raster.prefix import BLOCK, prefix_counts

    rng = np.random.default_rng(5)
    for n in (1, BLOCK - 1, BLOCK, 3 * BLOCK + 5, 100_001):
        m = rng.random((3, n)) < rng.uniform(0.05, 0.95)
        np.testing.assert_array_equal(np.asarray(prefix_counts(jnp.asarray(m))), np.cumsum(m, 1))
