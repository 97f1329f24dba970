"""Free-form deformation with a Bernstein lattice (Sederberg & Parry 1986, eqs. 1-3).

Notation: a box [lo, hi] with (l+1)(m+1)(n+1) control points P_ijk, local coordinates
(s, t, u) = (x - lo) / (hi - lo) in [0, 1]³, and
X(s, t, u) = Σ_ijk B_i^l(s) B_j^m(t) B_k^n(u) P_ijk with Bernstein polynomials B. The rest
lattice P_ijk = lo + (i/l, j/m, k/n)(hi - lo) reproduces every point exactly (linear precision).
"""

from __future__ import annotations

from math import comb

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from sculptjax.errors import InputError

__all__ = ["lattice_rest", "lattice_weights", "ffd"]


def _check_res(resolution):
    res = tuple(int(r) for r in resolution)
    if len(res) != 3 or min(res) < 1:
        raise InputError(f"lattice resolution must be three degrees >= 1, got {resolution}")
    return res


def lattice_rest(lo, hi, resolution=(2, 2, 2), *, dtype=jnp.float32) -> Float[Array, "L M N 3"]:
    """Control points (l+1, m+1, n+1, 3) of the undeformed lattice over the box [lo, hi]."""
    l, m, n = _check_res(resolution)
    lo = jnp.asarray(lo, dtype)
    hi = jnp.asarray(hi, dtype)
    g = jnp.stack(jnp.meshgrid(jnp.linspace(0, 1, l + 1, dtype=dtype), jnp.linspace(0, 1, m + 1, dtype=dtype),
                               jnp.linspace(0, 1, n + 1, dtype=dtype), indexing="ij"), -1)
    return lo + g * (hi - lo)


def _bernstein(t, degree):
    i = np.arange(degree + 1)
    binom = jnp.asarray([comb(degree, int(k)) for k in i], t.dtype)
    pw = jnp.asarray(i, t.dtype)
    return binom * t[:, None] ** pw * (1 - t[:, None]) ** (degree - pw)


def lattice_weights(points: Float[Array, "P 3"], lo, hi, resolution=(2, 2, 2)) -> Float[Array, "P L M N"]:
    """Trivariate Bernstein weights of each point (points outside the box are extrapolated)."""
    l, m, n = _check_res(resolution)
    lo = jnp.asarray(lo, points.dtype)
    hi = jnp.asarray(hi, points.dtype)
    stu = (points - lo) / (hi - lo)
    bs, bt, bu = _bernstein(stu[:, 0], l), _bernstein(stu[:, 1], m), _bernstein(stu[:, 2], n)
    return jnp.einsum("pi,pj,pk->pijk", bs, bt, bu)


def ffd(points: Float[Array, "P 3"], control_points: Float[Array, "L M N 3"], lo, hi) -> Float[Array, "P 3"]:
    """Deform points with a (moved) lattice over the box [lo, hi] (eq. 3)."""
    res = tuple(s - 1 for s in control_points.shape[:3])
    W = lattice_weights(points, lo, hi, res)
    return jnp.einsum("pijk,ijkc->pc", W, control_points.astype(W.dtype))
