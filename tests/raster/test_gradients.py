"""Gradients: interpolate and texture against finite differences (check_grads); antialias moves a
silhouette edge and the loss changes as its gradient predicts."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from jax.test_util import check_grads

from sculptjax.core import Camera
from sculptjax.errors import InputError
from sculptjax.raster import antialias, interpolate, raster_plan, rasterize, texture, texture_mipmaps

RES = 32


@pytest.fixture(scope="module")
def scene():
    m = trimesh.creation.icosphere(subdivisions=1)
    v = jnp.asarray(m.vertices * 0.9, jnp.float32)
    f = jnp.asarray(m.faces, jnp.int32)
    cam = Camera.from_spherical(15.0, 25.0, 3.0, 40.0, width=RES)
    pos = cam.to_clip(v)
    plan = raster_plan(pos, f, RES)  # fixed for the module: small shifts of pos keep it valid
    fr = rasterize(pos, f, RES, plan=plan)
    # Pixels well inside triangles that face the camera (grazing triangles have ill-conditioned
    # barycentrics, where a finite-difference step is not small).
    tri = np.asarray(fr.tri_id)
    fn = np.asarray(m.face_normals)
    facing = fn @ (np.asarray(cam.position) / np.linalg.norm(np.asarray(cam.position))) > 0.6
    interior = (tri >= 0) & (np.asarray(fr.bary).min(-1) > 0.1) & facing[np.maximum(tri, 0)]
    assert interior.sum() > 50
    return v, f, pos, jnp.asarray(interior, jnp.float32), plan


def test_interpolate_grads_attr_and_positions(scene, rng):
    v, f, pos, interior, plan = scene
    attr = jnp.asarray(rng.random((v.shape[0], 3)), jnp.float32)
    weights = jnp.asarray(rng.standard_normal((RES, RES, 3)), jnp.float32) * interior[..., None]
    fr = rasterize(pos, f, RES, plan=plan)

    def of_attr(a):
        return jnp.sum(weights * interpolate(a, fr, f))

    def of_pos(p):
        return jnp.sum(weights * interpolate(attr, rasterize(p, f, RES, plan=plan), f))

    check_grads(of_attr, (attr,), order=1, modes=["rev"], eps=0.1, atol=1e-2, rtol=1e-2)  # linear in attr
    check_grads(of_pos, (pos,), order=1, modes=["rev"], eps=1e-3, atol=2e-2, rtol=2e-2)
    assert float(jnp.abs(jax.grad(of_pos)(pos)).sum()) > 0


def test_interpolate_checks_concrete_faces_on_the_host_also_under_jit(scene):
    """Faces closed over by a jitted function are checked on the host (no traced min / max that
    would stop the trace), and faces that index past attr are refused, eagerly and under jit."""
    v, f, pos, _, plan = scene
    fr = rasterize(pos, f, RES, plan=plan)
    got = np.asarray(jax.jit(lambda a: interpolate(a, fr, f))(v))
    eager = np.asarray(interpolate(v, fr, f))  # dispatched op by op: equal to float32 rounding
    np.testing.assert_allclose(got, eager, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(interpolate(v, fr, np.asarray(f).tolist())), eager)
    for call in (lambda: interpolate(v[:-1], fr, f), lambda: jax.jit(lambda a: interpolate(a, fr, f))(v[:-1])):
        with pytest.raises(InputError, match="faces index outside"):
            call()


def test_interpolate_derivatives_match_finite_differences(scene, rng):
    v, f, pos, interior, plan = scene
    attr = jnp.asarray(rng.random((v.shape[0], 2)), jnp.float32)
    fr = rasterize(pos, f, RES, plan=plan, derivatives=True)
    val, da = interpolate(attr, fr, f, derivatives=True)
    # Moving the sampling point one pixel to the right = shifting geometry one pixel to the left.
    shift = jnp.array([2.0 / RES, 0.0, 0.0, 0.0], jnp.float32)
    p_l = pos - 0.01 * shift * pos[:, 3:4]  # 0.01 px, in clip space (x scales with w)
    p_r = pos + 0.01 * shift * pos[:, 3:4]
    fd = (interpolate(attr, rasterize(p_l, f, RES, plan=plan), f)
          - interpolate(attr, rasterize(p_r, f, RES, plan=plan), f)) / 0.02
    m = np.asarray(interior) > 0
    np.testing.assert_allclose(np.asarray(da[..., 0])[m], np.asarray(fd)[m], rtol=2e-2, atol=2e-3)


def _uv_off_kinks(rng, n, h, w):
    # Texel-space fractions in [0.2, 0.8]: away from the bilinear kinks at texel centres.
    cx = rng.integers(0, w - 1, n) + rng.uniform(0.2, 0.8, n)
    cy = rng.integers(0, h - 1, n) + rng.uniform(0.2, 0.8, n)
    return jnp.asarray(np.stack([(cx + 0.5) / w, 1 - (cy + 0.5) / h], -1), jnp.float32)


@pytest.mark.parametrize("wrap", ["clamp", "repeat"])
def test_texture_bilinear_grads(rng, wrap):
    img = jnp.asarray(rng.random((6, 9, 3)), jnp.float32)
    uv = _uv_off_kinks(rng, 24, 6, 9)
    wts = jnp.asarray(rng.standard_normal((24, 3)), jnp.float32)
    # jitted: one program instead of op-by-op compiles of every evaluation
    f = jax.jit(lambda im, u: jnp.sum(wts * texture(im, u, filter="linear", wrap=wrap)))
    check_grads(f, (img, uv), order=1, modes=["rev"], eps=1e-3, atol=2e-2, rtol=2e-2)


def test_texture_mipmap_grads(rng):
    img = jnp.asarray(rng.random((16, 16, 2)), jnp.float32)
    uv = _uv_off_kinks(rng, 16, 16, 16)
    # Footprints of 1.5 to 5 texels per pixel: fractional levels between 0 and 2.3.
    scale = jnp.asarray(rng.uniform(1.5, 5.0, (16, 1, 1)), jnp.float32) / 16.0
    uv_da = scale * jnp.asarray([[1.0, 0.3], [-0.2, 1.0]], jnp.float32)
    wts = jnp.asarray(rng.standard_normal((16, 2)), jnp.float32)
    f = jax.jit(lambda im, u, d: jnp.sum(wts * texture(im, u, filter="linear-mipmap-linear", uv_da=d)))
    check_grads(f, (img, uv, uv_da), order=1, modes=["rev"], eps=1e-3, atol=3e-2, rtol=3e-2)


# jitted once per shape and option set: a lookup is one program, not a compile per operation
_texture = jax.jit(texture, static_argnames=("filter", "wrap"))


def test_texture_values(rng):
    img = jnp.asarray(rng.random((4, 5, 3)), jnp.float32)
    r, c = np.meshgrid(np.arange(4), np.arange(5), indexing="ij")
    centres = jnp.asarray(np.stack([(c + 0.5) / 5, 1 - (r + 0.5) / 4], -1), jnp.float32)
    for filt in ("nearest", "linear"):
        np.testing.assert_allclose(np.asarray(_texture(img, centres, filter=filt)), np.asarray(img), atol=1e-6)
    uv = jnp.asarray(rng.random((10, 2)), jnp.float32)
    np.testing.assert_allclose(np.asarray(_texture(img, uv + 1.0, wrap="repeat")),
                               np.asarray(_texture(img, uv, wrap="repeat")), atol=1e-5)
    # a power-of-two side wraps by a bit mask: against numpy's mod, negative indices included
    img8 = rng.random((8, 16, 3)).astype(np.float32)
    uv8 = np.concatenate([rng.random((20, 2)) * 3 - 1.5, [[0.01, 0.99], [0.999, 0.001]]]).astype(np.float32)
    px, py = uv8[:, 0] * 16 - 0.5, (1 - uv8[:, 1]) * 8 - 0.5
    x0, y0 = np.floor(px).astype(int), np.floor(py).astype(int)
    fx, fy = (px - x0)[:, None], (py - y0)[:, None]
    t = lambda y, x: img8[np.mod(y, 8), np.mod(x, 16)]
    ref = ((t(y0, x0) * (1 - fx) + t(y0, x0 + 1) * fx) * (1 - fy)
           + (t(y0 + 1, x0) * (1 - fx) + t(y0 + 1, x0 + 1) * fx) * fy)
    np.testing.assert_allclose(np.asarray(_texture(jnp.asarray(img8), jnp.asarray(uv8), wrap="repeat")), ref,
                               atol=1e-5)
    far = _texture(img, jnp.array([[-3.0, 0.5 - 0.5 / 4 * 0]], jnp.float32), wrap="clamp")
    assert np.allclose(np.asarray(far)[0], np.asarray(_texture(img, jnp.array([[0.0, 0.5]]), wrap="clamp"))[0])
    # Mipmaps: lod 0 is bilinear; a footprint of 4 texels reads level 2 (box-filtered 4x4 blocks).
    big = jnp.asarray(rng.random((16, 16, 3)), jnp.float32)
    q = _uv_off_kinks(rng, 8, 4, 4)
    one = jnp.broadcast_to(jnp.eye(2, dtype=jnp.float32) / 16.0, (8, 2, 2))
    np.testing.assert_allclose(np.asarray(_texture(big, q, filter="linear-mipmap-linear", uv_da=one)),
                               np.asarray(_texture(big, q, filter="linear")), atol=1e-5)
    lvl2 = big.reshape(4, 4, 4, 4, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(np.asarray(_texture(big, q, filter="linear-mipmap-linear", uv_da=4 * one)),
                               np.asarray(_texture(lvl2, q, filter="linear")), atol=1e-5)
    assert texture_mipmaps(big).sizes == ((16, 16), (8, 8), (4, 4), (2, 2), (1, 1))


@pytest.mark.parametrize("bad", [np.zeros((4, 4)), np.zeros((2, 3, 4, 3)), np.zeros((0, 4, 3))])
def test_texture_rejects_non_hwc(bad):
    with pytest.raises(InputError, match="image must be an \\(H, W, C\\) texture"):
        texture(jnp.asarray(bad, jnp.float32), jnp.zeros((3, 2), jnp.float32))


# A slanted quad in front of an empty background (w = 1, so clip = NDC).
QUAD = np.array([[-0.61, -0.47, 0.0, 1.0], [0.53, -0.58, 0.0, 1.0],
                 [0.67, 0.49, 0.0, 1.0], [-0.45, 0.63, 0.0, 1.0]], np.float32)
QUAD_FACES = np.array([[0, 1, 2], [0, 2, 3]], np.int32)


# Module-level jitted functions with the plan static: every parametrization (and each shifted
# position of the finite difference) reuses the same compiled programs.
@partial(jax.jit, static_argnames="plan")
def _quad_loss(pos, weights, plan):
    fr = rasterize(pos, QUAD_FACES, RES, plan=plan)
    color = jnp.where(fr.tri_id[..., None] >= 0, jnp.array([1.0, 0.5], jnp.float32),
                      jnp.array([0.0, 0.2], jnp.float32))
    return jnp.sum(weights * antialias(color, fr, pos, QUAD_FACES))


_quad_grad = jax.jit(jax.grad(_quad_loss), static_argnames="plan")


@partial(jax.jit, static_argnames="plan")
@jax.grad
def _no_aa_grad(pos, weights, plan):
    hit = rasterize(pos, QUAD_FACES, RES, plan=plan).tri_id[..., None] >= 0
    return jnp.sum(weights * jnp.where(hit, 1.0, 0.0))


@pytest.fixture(scope="module")
def quad_plan():
    """The quad's raster plan, measured once: it fixes the compiled rasterizer for every test."""
    return raster_plan(jnp.asarray(QUAD), QUAD_FACES, RES)


@pytest.mark.parametrize("vertex, axis", [(1, 0), (2, 1), (0, 0)])
def test_antialias_gradient_predicts_silhouette_motion(rng, quad_plan, vertex, axis):
    pos = jnp.asarray(QUAD)
    weights = jnp.asarray(rng.uniform(0.5, 1.5, (RES, RES, 2)), jnp.float32)
    g = _quad_grad(pos, weights, plan=quad_plan)[vertex, axis]
    d = 1e-3
    e = jnp.zeros_like(pos).at[vertex, axis].set(d)
    fd = (_quad_loss(pos + e, weights, plan=quad_plan) - _quad_loss(pos - e, weights, plan=quad_plan)) / (2 * d)
    assert abs(float(fd)) > 1.0  # moving the silhouette changes the image
    assert np.sign(float(g)) == np.sign(float(fd))
    assert abs(float(g) - float(fd)) <= 0.1 * abs(float(fd)), (float(g), float(fd))
    # Without antialiasing the rasterized image has no gradient with respect to positions.
    no_aa = _no_aa_grad(pos, weights, plan=quad_plan)
    assert float(jnp.abs(no_aa).sum()) == 0.0


def test_antialias_leaves_interior_edges_alone(scene):
    v, f, pos, _, plan = scene
    fr = rasterize(pos, f, RES, plan=plan)
    hit = fr.tri_id >= 0
    color = jnp.where(hit[..., None], jnp.array([0.8, 0.3, 0.1], jnp.float32), 0.0)
    out = np.asarray(jax.jit(lambda c: antialias(c, fr, pos, f))(color))  # one program, not op by op
    changed = np.any(np.abs(out - np.asarray(color)) > 1e-7, -1)
    h = np.asarray(hit)
    border = np.zeros_like(h)
    border[:, :-1] |= h[:, :-1] != h[:, 1:]
    border[:, 1:] |= h[:, :-1] != h[:, 1:]
    border[:-1] |= h[:-1] != h[1:]
    border[1:] |= h[:-1] != h[1:]
    assert changed.any()
    assert not np.any(changed & ~border)  # only pixels next to the silhouette move
