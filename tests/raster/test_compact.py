"""Compaction of the candidate triangles (plan.compact): same image as without it, overflow runs
further passes and never drops a triangle, gradients agree, the candidate test is a superset."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from sculptjax.core import Camera, Mesh, Scene, sample_spherical_cameras
from sculptjax.raster import interpolate, raster_plan, rasterize, render, render_precompute
from sculptjax.raster.clip import triangle_setup
from sculptjax.raster.compact import candidates
from sculptjax.raster.render import _render_jit
from tests.conftest import assert_programs_agree

RES = 64


@pytest.fixture(scope="module")
def bumpy():
    m = trimesh.creation.icosphere(subdivisions=4)
    v = m.vertices * (1.0 + 0.1 * np.sin(5 * m.vertices[:, :1]) * np.cos(3 * m.vertices[:, 1:2]))
    return jnp.asarray(0.8 * v, jnp.float32), jnp.asarray(m.faces, jnp.int32)


@pytest.fixture(scope="module")
def views(bumpy):
    v, _ = bumpy
    cams, _ = sample_spherical_cameras(jax.random.PRNGKey(5), 3, distance_range=(1.6, 3.0),
                                       fovy_range=(30.0, 50.0), width=RES)
    return jax.vmap(lambda c: c.to_clip(v))(cams)


@jax.jit
def _culled_candidates(pos, faces):
    """(B, F) candidates of every view with back faces culled, as one program."""
    return jax.vmap(lambda p: candidates(p, faces, True))(pos)


def test_plan_compacts_only_where_it_pays(bumpy, views):
    v, f = bumpy
    culled = raster_plan(views, f, RES, cull_backfaces=True)
    assert 0 < culled.compact < 0.75 * f.shape[0]
    n = int(np.asarray(_culled_candidates(views, f)).sum(1).max())
    assert n <= culled.compact <= 1.2 * n
    assert raster_plan(views, f, RES).compact == 0  # two-sided: nearly all are candidates
    assert raster_plan(views, f, RES, cull_backfaces=True, compact=False).compact == 0


@partial(jax.jit, static_argnames=("plan",))
def _fragments_and_gradient(pos, faces, attr, plan):
    """Culled fragments (with derivatives) of every view and the gradient with respect to pos of
    a loss on the attributes interpolated with them: one program per plan."""
    def loss(p):
        frags = rasterize(p, faces, RES, plan=plan, cull_backfaces=True, derivatives=True)
        return jnp.sum(interpolate(attr, frags, faces) ** 2), frags

    grad, frags = jax.grad(loss, has_aux=True)(pos)
    return frags, grad


@pytest.fixture(scope="module")
def compacted(bumpy, views):
    """Fragments and gradients of the views without compaction, with the measured compaction
    capacity and with one far too small (two or three passes per view), computed once: the
    fragment and the gradient tests compare the same three runs."""
    v, f = bumpy
    plan = raster_plan(views, f, RES, cull_backfaces=True)
    attr = jnp.asarray(np.random.default_rng(0).random((v.shape[0], 2)), jnp.float32)
    plans = {"off": plan._replace(compact=0), "measured": plan,
             "tight": plan._replace(compact=int(0.3 * plan.compact))}
    return {k: _fragments_and_gradient(views, f, attr, p) for k, p in plans.items()}


@pytest.mark.default_xla  # bit for bit under the default pipeline (make test-slow); here to rounding
def test_compacted_fragments_equal_uncompacted(compacted):
    ref = compacted["off"][0]
    for name in ("measured", "tight"):
        got = compacted[name][0]
        assert_programs_agree(got.tri_id, ref.tri_id)
        assert_programs_agree(got.zw, ref.zw)
        np.testing.assert_allclose(np.asarray(got.bary), np.asarray(ref.bary), atol=1e-6)
        np.testing.assert_allclose(np.asarray(got.bary_db), np.asarray(ref.bary_db), rtol=1e-4,
                                   atol=1e-6 * float(np.abs(np.asarray(ref.bary_db)).max()))
    assert int(ref.spilled.max()) == 0
    assert int(compacted["tight"][0].spilled.min()) > 0


def test_compaction_overflow_keeps_gradients(compacted):
    ref = np.asarray(compacted["off"][1])
    for name in ("measured", "tight"):
        g = np.asarray(compacted[name][1])
        np.testing.assert_allclose(g, ref, rtol=1e-4, atol=1e-5 * float(np.abs(ref).max()))


@partial(jax.jit, static_argnames=("cull",))
def _valid_and_candidates(pos, faces, cull):
    """The triangles the setup keeps at 37 x 53 pixels and the candidates, in one program per
    culling mode (the trials share their shapes)."""
    return triangle_setup(pos, faces, 37, 53, cull).valid[:-1], candidates(pos, faces, cull)


def test_candidates_contain_every_triangle_the_setup_keeps():
    # random triangles, some with vertices behind the eye, many nearly edge-on
    rng = np.random.default_rng(2)
    for trial in range(6):
        F = 2000
        xy = rng.uniform(-1.5, 1.5, (F, 1, 2)) + rng.normal(0, [0.3, 0.01, 1e-4][trial % 3], (F, 3, 2))
        w = rng.uniform(0.2, 3.0, (F, 3, 1))
        if trial % 2:
            w[rng.random((F, 3)) < 0.1] *= -1
        z = rng.uniform(-1.2, 1.2, (F, 3, 1))
        pos = jnp.asarray(np.concatenate([xy * np.abs(w), z * np.abs(w), w], 2).reshape(3 * F, 4), jnp.float32)
        faces = jnp.arange(3 * F, dtype=jnp.int32).reshape(F, 3)
        for cull in (False, True):
            valid, cand = (np.asarray(a) for a in _valid_and_candidates(pos, faces, cull))
            assert not np.any(valid & ~cand), (trial, cull)
            if cull:
                assert cand.mean() < 0.8


def test_compacted_render_equals_uncompacted_and_does_not_recompile(bumpy):
    v, f = bumpy
    tex = np.random.default_rng(1).random((32, 32, 3)).astype(np.float32)
    uv = np.asarray(v[:, :2]) * 0.5 + 0.5
    mesh = Mesh.create(np.asarray(v), np.asarray(f), uvs=uv, uv_faces=np.asarray(f), texture=tex)
    cam = Camera.from_spherical(10.0, 30.0, 2.5, 40.0, width=RES)
    scene = Scene.create([mesh], cam)
    pre = render_precompute(scene, cull_backfaces=True)
    assert pre.plan.compact > 0
    off = pre._replace(plan=pre.plan._replace(compact=0))
    tight = pre._replace(plan=pre.plan._replace(compact=int(0.3 * pre.plan.compact)))
    kw = dict(shading="official", cull_backfaces=True)
    ref = render(scene, precomputed=off, **kw)
    for p in (pre, tight):
        got = render(scene, precomputed=p, **kw)
        for name in ("rgb", "mask", "depth", "normals", "control_depth"):
            np.testing.assert_allclose(np.asarray(getattr(got, name)), np.asarray(getattr(ref, name)),
                                       atol=1e-5, err_msg=name)
    n0 = _render_jit._cache_size()
    for az in (35.0, 50.0):  # other cameras: the same compiled program
        render(scene, Camera.from_spherical(10.0, az, 2.6, 40.0, width=RES), precomputed=pre, **kw)
    assert _render_jit._cache_size() == n0
