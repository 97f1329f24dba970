"""Density grid: chunking invariance, grid geometry, NaN reporting."""

import jax.numpy as jnp
import numpy as np
import pytest

from sculptjax.errors import InputError, NumericalError
from sculptjax.extract import Field, evaluate_grid, evaluate_points, sphere_field
from sculptjax.extract.field import sdf_to_density


def test_grid_matches_direct_evaluation_and_chunking():
    f = sphere_field(radius=0.5, center=(0.1, -0.05, 0.0))
    g1 = evaluate_grid(f, (9, 10, 11), chunk_size=37, with_albedo=True)
    g2 = evaluate_grid(f, (9, 10, 11), chunk_size=1 << 20, with_albedo=True, progress=True)
    np.testing.assert_array_equal(g1.density, g2.density)
    np.testing.assert_array_equal(g1.albedo, g2.albedo)
    axes = [np.linspace(-1, 1, n) for n in (9, 10, 11)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    d, a = evaluate_points(f, pts, chunk_size=100)
    np.testing.assert_allclose(g1.density.reshape(-1), d, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(g1.albedo.reshape(-1, 3), a, rtol=1e-5, atol=1e-5)
    # the field itself at one grid point: (i, j, k) = (4, 0, 10) -> x = 0, y = -1, z = 1
    dd, _ = f.fn(f.params, jnp.asarray([[0.0, -1.0, 1.0]]))
    np.testing.assert_allclose(g1.density[4, 0, 10], float(dd[0]), rtol=1e-5)
    np.testing.assert_allclose(g1.spacing, [2 / 8, 2 / 9, 2 / 10], rtol=1e-6)


def test_density_is_half_alpha_on_the_surface():
    s = jnp.asarray([-1.0, -0.01, 0.0, 0.01, 1.0])
    d = np.asarray(sdf_to_density(s, 50.0, 0.02))
    assert d[2] == pytest.approx(25.0)
    assert np.all(np.diff(d) < 0)  # decreasing outward
    assert d[0] == pytest.approx(50.0, abs=1e-3) and d[-1] == pytest.approx(0.0, abs=1e-3)


def _nan_field():
    def fn(params, p):
        bad = (p[:, 0] > 0.5) & (p[:, 2] < -0.25)
        d = jnp.where(bad, jnp.nan, 1.0 - jnp.linalg.norm(p, axis=1))
        return d, jnp.zeros_like(p)

    return Field(fn, {}, jnp.asarray([[-1.0] * 3, [1.0] * 3]))


def test_nan_field_reports_region():
    with pytest.raises(NumericalError) as e:
        evaluate_grid(_nan_field(), 17)
    msg = str(e.value)
    assert "NaN" in msg
    # grid step 0.125: the NaN box is x in [0.625, 1], z in [-1, -0.375]
    assert "x in [0.625, 1]" in msg and "z in [-1, -0.375]" in msg and "y in [-1, 1]" in msg


def test_bad_resolution_and_bbox():
    f = sphere_field()
    with pytest.raises(InputError):
        evaluate_grid(f, 1)
    with pytest.raises(InputError):
        evaluate_grid(f, 8, bbox=[[0, 0, 0], [1, -1, 1]])
