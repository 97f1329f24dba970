"""ARAP: invariance at rest, parity with libigl's arap_solve, implicit gradients, error paths."""

import igl
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from sculptjax.deform import arap, arap_energy, arap_precompute, arap_solve
from sculptjax.errors import InputError


@pytest.fixture
def x64():
    """float64 globally (pure_callback runs on another thread, where a context manager is not seen)."""
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", False)


def _problem(sub=2, nb=8, seed=0, amp=0.3):
    m = trimesh.creation.icosphere(subdivisions=sub)
    V, F = np.asarray(m.vertices), np.asarray(m.faces)
    rng = np.random.default_rng(seed)
    V = V * np.array([1.0, 0.8, 1.3])  # not a sphere: rotations differ per vertex
    b = rng.choice(len(V), nb, replace=False).astype(np.int32)
    bc = V[b] + amp * rng.standard_normal((nb, 3))
    return V, F, b, bc


def _igl(V, F, b, bc, U, iters):
    d = igl.ARAPData()
    d.max_iter = iters
    d.energy = igl.ARAP_ENERGY_TYPE_SPOKES_AND_RIMS
    igl.arap_precomputation(V, F.astype(np.int64), 3, b, d)
    return igl.arap_solve(bc, d, U)


def test_handles_at_rest_give_rest_shape():
    # the float32 test's handles: the same shapes, so the same compiled solve
    V, F, b, _ = _problem(seed=2)
    r = arap(jnp.asarray(V, jnp.float32), F, b, jnp.asarray(V[b], jnp.float32), max_iters=5, tol=0.0)
    np.testing.assert_allclose(np.asarray(r.vertices), V, atol=2e-6)
    assert float(r.energy) < 1e-8
    assert int(r.iterations) == 5


@pytest.mark.parametrize("seed", [0, 1])
def test_parity_with_libigl(x64, seed):
    V, F, b, bc = _problem(seed=seed)
    U0 = V.copy()
    U0[b] = bc
    ref = _igl(V, F, b, bc, U0, 10)
    ours = arap(jnp.asarray(V), F, b, jnp.asarray(bc), max_iters=10, tol=0.0)
    assert ours.vertices.dtype == jnp.float64
    # libigl fits rotations with a single-precision SVD, hence 1e-5 rather than 1e-12
    np.testing.assert_allclose(np.asarray(ours.vertices), ref, atol=1e-5)
    e_ref = float(arap_energy(jnp.asarray(V), jnp.asarray(ref), jnp.asarray(F)))
    assert abs(float(ours.energy) - e_ref) <= 1e-5 * e_ref
    assert int(ours.iterations) == 10
    # ten chained one-iteration solves equal one ten-iteration solve (on both sides)
    U_igl, U_ours = U0.copy(), jnp.asarray(V)
    data = arap_precompute(jnp.asarray(V), F, b)
    for _ in range(10):
        U_igl = _igl(V, F, b, bc, U_igl, 1)
        U_ours = arap_solve(data, jnp.asarray(bc), max_iters=1, tol=0.0, init=U_ours).vertices
    np.testing.assert_allclose(U_igl, ref, atol=1e-12)
    np.testing.assert_allclose(np.asarray(U_ours), np.asarray(ours.vertices), atol=1e-10)


def test_float32_close_to_libigl_and_energy_decreases():
    V, F, b, bc = _problem(sub=2, seed=2)
    U0 = V.copy()
    U0[b] = bc
    ref = _igl(V, F, b, bc, U0, 10)
    data = arap_precompute(jnp.asarray(V, jnp.float32), F, b)
    r10 = arap_solve(data, jnp.asarray(bc, jnp.float32), max_iters=10, tol=0.0)
    np.testing.assert_allclose(np.asarray(r10.vertices), ref, atol=1e-4)
    e1 = float(arap_solve(data, jnp.asarray(bc, jnp.float32), max_iters=1, tol=0.0).energy)
    energies = [e1, float(r10.energy)]
    assert energies[0] > energies[1]
    # tolerance stops early once converged
    conv = arap_solve(data, jnp.asarray(bc, jnp.float32), max_iters=500, tol=1e-5)
    assert 10 < int(conv.iterations) < 500
    assert float(conv.energy) <= energies[1]


def test_implicit_gradient_matches_finite_differences(x64):
    V, F, b, bc = _problem(sub=1, nb=5, seed=3, amp=0.2)
    data = arap_precompute(jnp.asarray(V), F, b)
    w = jnp.asarray(np.random.default_rng(1).standard_normal(V.shape))

    def loss(t):
        return jnp.sum(w * arap_solve(data, t, max_iters=500, tol=1e-11).vertices)

    # one compiled program gives the gradient and the losses of the differences (an eager grad of
    # the jitted solve compiles its forward, linearised and transposed parts apart)
    value_and_grad = jax.jit(jax.value_and_grad(loss))
    t0 = jnp.asarray(bc)
    g = np.asarray(value_and_grad(t0)[1])
    eps = 1e-5
    for i, j in [(0, 0), (2, 1), (4, 2)]:
        e = jnp.zeros_like(t0).at[i, j].set(eps)
        fd = (float(value_and_grad(t0 + e)[0]) - float(value_and_grad(t0 - e)[0])) / (2 * eps)
        assert abs(g[i, j] - fd) <= 1e-4 * max(1.0, abs(fd)), (i, j, g[i, j], fd)


def test_errors_name_the_problem():
    V, F, b, bc = _problem(sub=1)
    with pytest.raises(InputError, match="outside"):
        arap(V, F, np.array([0, len(V)]), bc[:2])
    with pytest.raises(InputError, match="repeated"):
        arap(V, F, np.array([1, 1]), bc[:2])
    with pytest.raises(InputError, match="shape"):
        arap(V, F, b, bc[:-1])
    bad = bc.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        arap(V, F, b, bad)
    with pytest.raises(InputError, match="outside"):
        arap(V, np.array([[0, 1, len(V)]]), b, bc)
