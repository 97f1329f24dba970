"""Sampling, volume rendering and SDS: analytic cases with known answers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sculptjax.errors import ConfigError
from sculptjax.nerf.field import FieldConfig, field_apply, field_with_normals, init_field
from sculptjax.nerf.hash_encoding import HashEncodingConfig
from sculptjax.nerf.sampling import (importance_edges, occupancy_grid_init, occupancy_grid_update,
                                     occupancy_lookup, occupied_edges, ray_aabb, stratified_edges)
from sculptjax.nerf.sds import (SDSConfig, ddpm_alphas_cumprod, make_sds_guidance, sds_loss,
                                sds_weight, timestep_range)
from sculptjax.nerf.volume_render import composite

TINY = FieldConfig(radius=1.0, encoding=HashEncodingConfig(n_levels=3, log2_hashmap_size=10, base_resolution=4,
                                                           per_level_scale=2.0), mlp_width=8, mlp_hidden_layers=1)


def test_ray_aabb():
    o = jnp.array([[-3.0, 0.0, 0.0], [0.0, 0.0, 0.0], [-3.0, 5.0, 0.0]])
    d = jnp.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    near, far, hit = ray_aabb(o, d, 1.0)
    np.testing.assert_allclose(near, [2.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(far, [4.0, 1.0, 0.0], atol=1e-6)
    assert hit.tolist() == [True, True, False]


# jitted (n static), as the renderer calls them: one program per call, not one per op
_stratified = jax.jit(stratified_edges, static_argnums=3)
_importance = jax.jit(importance_edges, static_argnums=3)


def test_stratified_and_importance(key):
    near, far = jnp.array([1.0, 2.0]), jnp.array([3.0, 5.0])
    e = _stratified(key, near, far, 16)
    assert e.shape == (2, 17)
    assert bool(jnp.all(jnp.diff(e, axis=-1) >= 0))
    np.testing.assert_allclose(e[:, 0], near); np.testing.assert_allclose(e[:, -1], far)
    # all weight in one bin: resampled edges fall inside that bin
    w = jnp.zeros((2, 16)).at[:, 5].set(1.0)
    f = _importance(key, e, w, 64, pad=0.0)
    lo, hi = e[:, 5:6], e[:, 6:7]
    assert bool(jnp.all((f >= lo - 1e-5) & (f <= hi + 1e-5)))
    # uniform weights: the resampled points are (close to) uniform over [near, far]
    g = _importance(key, e, jnp.ones((2, 16)), 2000)
    np.testing.assert_allclose(jnp.mean(g, axis=-1), 0.5 * (near + far), rtol=0.02)


def test_composite_matches_closed_form():
    # constant density sigma on [0, L]: opacity 1 - exp(-sigma L), colour blends with background
    s, L, n = 0.7, 2.0, 400
    edges = jnp.linspace(0.0, L, n + 1)[None]
    sigma = jnp.full((1, n), s)
    rgb = jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0]), (1, n, 3))
    out = composite(sigma, rgb, edges, jnp.array([0.0, 0.0, 1.0]))
    a = 1 - np.exp(-s * L)
    np.testing.assert_allclose(out["opacity"], [a], rtol=1e-4)
    np.testing.assert_allclose(out["rgb"][0], [a, 0, 1 - a], rtol=1e-4, atol=1e-5)
    # expected depth of an exponential truncated at L: (1 - e^{-sL}(1 + sL)) / s
    np.testing.assert_allclose(out["depth"], [(1 - np.exp(-s * L) * (1 + s * L)) / s], rtol=1e-4)


# jitted (the config static), as training calls them: one program per function, not one per op
_init_field = jax.jit(init_field, static_argnums=1)


def test_field_blob_and_normals(key):
    params = _init_field(key, TINY)
    # the blob bias dominates at init: dense at the centre, empty outside the bound
    pts = jnp.array([[0.0, 0.0, 0.0], [0.9, 0.0, 0.0], [1.5, 0.0, 0.0]])
    sigma, albedo = jax.jit(field_apply, static_argnums=2)(params, pts, TINY)
    assert float(sigma[0]) > 5.0 and float(sigma[1]) < float(sigma[0]) and float(sigma[2]) == 0.0
    assert albedo.shape == (3, 3) and bool(jnp.all((albedo > 0) & (albedo < 1)))
    # analytic normals of the blob point outward (radially) and have unit length
    x = jnp.array([[0.3, 0.1, -0.2], [-0.1, 0.35, 0.2]])
    _, _, n = jax.jit(field_with_normals, static_argnums=2)(jax.tree_util.tree_map(jnp.zeros_like, params), x, TINY)
    np.testing.assert_allclose(jnp.linalg.norm(n, axis=-1), 1.0, rtol=1e-5)
    np.testing.assert_allclose(n, x / jnp.linalg.norm(x, axis=-1, keepdims=True), atol=1e-5)


@jax.jit
def _occupancy_case(key):
    """A grid refreshed from a ball of density (radius 0.4), three lookups and 32 samples of a ray
    along x: one program."""
    dens = lambda p: jnp.where(jnp.linalg.norm(p, axis=-1) < 0.4, 100.0, 0.0)  # noqa: E731
    grid = occupancy_grid_update(occupancy_grid_init(16), key, dens, 1.0, decay=0.0, threshold=0.01)
    inside = occupancy_lookup(grid, jnp.array([[0.0, 0.0, 0.0], [0.9, 0.9, 0.9], [2.0, 0, 0]]), 1.0)
    o = jnp.array([[-3.0, 0.0, 0.0]]); d = jnp.array([[1.0, 0.0, 0.0]])
    near, far, _ = ray_aabb(o, d, 1.0)
    return grid, inside, occupied_edges(key, grid, o, d, near, far, 32, 1.0)


def test_occupancy_grid(key):
    grid, inside, e = _occupancy_case(key)
    assert 0 < int(grid.occupied.sum()) < 16 ** 3 // 4
    assert inside.tolist() == [True, False, False]
    mid = 0.5 * (e[:, 1:] + e[:, :-1])
    # every sample lies in the occupied slab |x| < ~0.5 (t in [2.5, 3.5])
    assert bool(jnp.all((mid > 2.4) & (mid < 3.6)))


def test_timestep_schedule():
    cfg = SDSConfig()
    for step, (lo, hi) in [(0, (400, 850)), (100, (300, 675)), (200, (200, 500)), (1000, (200, 500))]:
        a, b = timestep_range(step, cfg)
        assert (int(a), int(b)) == (lo, hi)
    with pytest.raises(ConfigError):
        SDSConfig(min_step_start=0.9, max_step_start=0.5)


def test_sds_gradient_is_weighted_residual(key):
    x = jax.random.normal(key, (2, 4, 4, 3))
    eps_hat = jax.random.normal(jax.random.PRNGKey(1), x.shape)
    noise = jax.random.normal(jax.random.PRNGKey(2), x.shape)
    ab = ddpm_alphas_cumprod()
    t = jnp.array([300, 700])
    w = sds_weight(ab, t)
    np.testing.assert_allclose(w, 1 - ab[t])
    g = jax.grad(sds_loss)(x, eps_hat, noise, w)
    np.testing.assert_allclose(g, w[:, None, None, None] * (eps_hat - noise) / 2, rtol=1e-5, atol=1e-6)


def test_sds_with_analytic_guidance_converges_to_target(key):
    """A prior whose denoised estimate is always the target image: SDS pulls a free image onto it."""
    cfg = SDSConfig(resolution=8)
    ab = ddpm_alphas_cumprod()
    target = jax.random.uniform(jax.random.PRNGKey(5), (8, 8, 3))

    def eps_fn(x_t, t, views):
        a = ab[t][:, None, None, None]
        return (x_t - jnp.sqrt(a) * target) / jnp.sqrt(1 - a)

    guidance = make_sds_guidance(eps_fn, lambda im: im, ab, cfg)
    img = jnp.full((2, 16, 16, 3), 0.5)   # rendered at 16, resized to 8 inside the guidance

    @jax.jit
    def step(img, k, s):
        return img - 2.0 * jax.grad(guidance)(img, None, k, s)

    err0 = float(jnp.abs(jax.image.resize(img, (2, 8, 8, 3), "bilinear", antialias=False) - target).mean())
    for s in range(150):
        img = step(img, jax.random.fold_in(key, s), s)
    err = float(jnp.abs(jax.image.resize(img, (2, 8, 8, 3), "bilinear", antialias=False) - target).mean())
    assert err < 0.05 * err0


def _chunk_loss(p, render, rcfg, o, d, bg):
    out = render(p, TINY, rcfg, o, d, jax.random.PRNGKey(0), bg)
    # (normal_perturb_delta is left out: its perturbation is random, drawn per chunk)
    return jnp.sum(out["rgb"] ** 2) + jnp.sum(out["normal"] ** 2) + jnp.sum(out["opacity"]), out


# one compiled program per (render, config) gives the outputs and the gradient: the compared
# outputs and gradients come from the programs whose memory is analysed
_chunk_grad = jax.jit(jax.grad(_chunk_loss, has_aux=True), static_argnums=(1, 2))


def test_chunked_render_equals_render_and_bounds_memory(key):
    # render_rays_chunked: the same outputs and gradients as one render_rays call (no jitter), and
    # a gradient through analytic normals whose memory follows the chunk, not the number of rays
    from sculptjax.nerf.volume_render import RenderConfig, render_rays, render_rays_chunked

    params = _init_field(key, TINY)
    r = 96
    o = jnp.broadcast_to(jnp.array([0.0, 0.0, 3.0]), (r, 3))
    d = jax.random.normal(jax.random.PRNGKey(2), (r, 3)) * 0.15 + jnp.array([0.0, 0.0, -1.0])
    d = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    bg = jnp.ones(3)

    whole = RenderConfig(num_samples=32, randomized=False, normals=True, chunk=r)
    part = RenderConfig(num_samples=32, randomized=False, normals=True, chunk=16)
    mem, grads, outs = {}, {}, {}
    for name, render, rcfg in (("whole", render_rays, whole), ("part", render_rays_chunked, part)):
        compiled = _chunk_grad.lower(params, render, rcfg, o, d, bg).compile()
        grads[name], outs[name] = compiled(params, o, d, bg)
        m = compiled.memory_analysis()
        if m is None:
            pytest.skip("this backend reports no memory analysis")
        mem[name] = m.temp_size_in_bytes
    a, b = outs["whole"], outs["part"]
    assert set(a) == set(b)
    for k in ("rgb", "opacity", "depth", "weights", "normal", "sample_normals"):
        np.testing.assert_allclose(np.asarray(b[k]), np.asarray(a[k]), rtol=1e-5, atol=1e-6)
    for x, y in zip(jax.tree_util.tree_leaves(grads["whole"]), jax.tree_util.tree_leaves(grads["part"])):
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=1e-3, atol=1e-5 * float(jnp.abs(x).max() + 1e-30))
    assert mem["part"] < 0.5 * mem["whole"]
