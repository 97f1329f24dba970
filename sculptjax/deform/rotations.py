"""Rotation utilities: conversions and the reflection-safe best-fit rotation (polar factor).

Notation: R a 3x3 rotation (det +1) acting on column vectors, q = (w, x, y, z) a unit quaternion,
axis-angle a 3-vector whose direction is the axis and whose length is the angle in radians.
Euler angles are in degrees and applied in the order of ``order`` about fixed (extrinsic) world
axes, so ``euler_to_matrix([a, b, c], 'xyz') = Rz(c) @ Ry(b) @ Rx(a)`` (Blender's XYZ Euler).

``fit_rotations(S)`` returns, for each covariance ``S = Σ w e eᵀ'`` of rest edges e and deformed
edges e', the rotation maximising tr(R S) (Sorkine & Alexa 2007, eq. 6; reflections excluded as in
libigl's ``fit_rotations``). It runs a batched cyclic Jacobi eigensolver on SᵀS written with
elementwise ops (LAPACK's per-matrix SVD call is far slower for many small matrices on CPU) and has a
custom JVP from the polar-decomposition derivative, which stays finite for repeated singular
values (an SVD's derivative does not).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["axis_angle_to_matrix", "quaternion_to_matrix", "matrix_to_quaternion",
           "euler_to_matrix", "rotation_about_axis", "fit_rotations"]


def _skew(v):
    z = jnp.zeros_like(v[..., 0])
    return jnp.stack([jnp.stack([z, -v[..., 2], v[..., 1]], -1),
                      jnp.stack([v[..., 2], z, -v[..., 0]], -1),
                      jnp.stack([-v[..., 1], v[..., 0], z], -1)], -2)


@jax.jit  # one program when called eagerly (building an edit), not one per array operation
def axis_angle_to_matrix(aa: Float[Array, "... 3"]) -> Float[Array, "... 3 3"]:
    """Rodrigues' formula; smooth at zero (Taylor terms below 1e-4 rad), differentiable."""
    theta2 = jnp.sum(aa * aa, -1)[..., None, None]
    small = theta2 < 1e-8
    t2 = jnp.where(small, 1.0, theta2)
    theta = jnp.sqrt(t2)
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(theta)) / t2)
    K = _skew(aa)
    eye = jnp.eye(3, dtype=aa.dtype)
    return eye + a * K + b * (K @ K)


def rotation_about_axis(axis: Float[Array, "... 3"], degrees) -> Float[Array, "... 3 3"]:
    """Rotation by ``degrees`` about a (not necessarily unit) axis, right-hand rule."""
    axis = jnp.asarray(axis)
    n = axis / jnp.linalg.norm(axis, axis=-1, keepdims=True)
    return axis_angle_to_matrix(n * jnp.deg2rad(jnp.asarray(degrees, axis.dtype))[..., None])


def quaternion_to_matrix(q: Float[Array, "... 4"]) -> Float[Array, "... 3 3"]:
    """Rotation matrix of a quaternion (w, x, y, z); it is normalised first."""
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def matrix_to_quaternion(R: Float[Array, "... 3 3"]) -> Float[Array, "... 4"]:
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix (Shepperd's branch choice)."""
    m = R
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = jnp.stack([
        jnp.stack([1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
        jnp.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
                   m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
        jnp.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0],
                   1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2], m[..., 1, 2] + m[..., 2, 1]], -1),
        jnp.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1],
                   1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2]], -1)], -2)  # ... 4 4
    diag = jnp.stack([1 + tr, 1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
                      1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
                      1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2]], -1)
    k = jnp.argmax(diag, -1)
    q = jnp.take_along_axis(cands, k[..., None, None], -2)[..., 0, :]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return jnp.where(q[..., :1] < 0, -q, q)


_AXES = {"x": 0, "y": 1, "z": 2}


def euler_to_matrix(angles_deg: Float[Array, "... 3"], order: str = "xyz") -> Float[Array, "... 3 3"]:
    """Extrinsic Euler rotation: rotate about world ``order[0]`` first, then ``order[1]``, ``order[2]``."""
    from sculptjax.errors import InputError

    order = order.lower()
    if len(order) != 3 or set(order) - set("xyz"):
        raise InputError(f"Euler order must be three letters from x, y, z (e.g. 'xyz'), got {order!r}")
    return _euler_to_matrix(jnp.asarray(angles_deg), order)


@partial(jax.jit, static_argnames=("order",))
def _euler_to_matrix(angles_deg, order: str):
    R = None
    for i, ax in enumerate(order):
        axis = jnp.zeros(3, angles_deg.dtype).at[_AXES[ax]].set(1.0)
        Ri = axis_angle_to_matrix(axis * jnp.deg2rad(angles_deg[..., i])[..., None])
        R = Ri if R is None else Ri @ R
    return R


# ---------------------------------------------------------------------------- best-fit rotations
# Everything below works on components: a 3x3 matrix is a 3x3 nested list of (...,) arrays and a
# vector a list of three. XLA on CPU is several times faster on such struct-of-arrays code than on
# (..., 3, 3) arrays whose minor dimension is 3.
def _jacobi_eigh(a, sweeps: int):
    """Cyclic Jacobi on a symmetric 3x3 (components ``a[i][j]``): eigenvalues [3], eigenvectors
    v[i][k] (column k is the k-th eigenvector)."""
    keys = [(i, j) for i in range(3) for j in range(i, 3)]
    one = jnp.ones_like(a[0][0])
    zero = jnp.zeros_like(one)
    tiny = jnp.finfo(one.dtype).tiny

    def sweep(_, carry):
        upper, v = carry
        a = dict(zip(keys, upper))
        v = [list(row) for row in v]
        g = lambda i, j: a[(min(i, j), max(i, j))]  # noqa: E731
        for p, q in ((0, 1), (0, 2), (1, 2)):
            r = 3 - p - q
            apq, app, aqq = g(p, q), g(p, p), g(q, q)
            nz = jnp.abs(apq) > tiny
            tau = (aqq - app) / (2.0 * jnp.where(nz, apq, 1.0))
            t = jnp.where(tau >= 0, 1.0, -1.0) / (jnp.abs(tau) + jnp.sqrt(1.0 + tau * tau))
            t = jnp.where(nz, t, 0.0)
            c = jax.lax.rsqrt(1.0 + t * t)
            s = t * c
            arp, arq = g(r, p), g(r, q)
            a[(p, p)] = app - t * apq
            a[(q, q)] = aqq + t * apq
            a[(min(p, q), max(p, q))] = zero
            a[(min(r, p), max(r, p))] = c * arp - s * arq
            a[(min(r, q), max(r, q))] = s * arp + c * arq
            for i in range(3):
                vip, viq = v[i][p], v[i][q]
                v[i][p] = c * vip - s * viq
                v[i][q] = s * vip + c * viq
        return tuple(a[k] for k in keys), tuple(tuple(row) for row in v)

    # one sweep per loop iteration: the program holds the sweep once, not ``sweeps`` times (the
    # rotations appear in every ARAP program, several times in a gradient's), and XLA does not
    # re-compute the whole chain inside one huge fusion
    v0 = tuple(tuple(one if i == j else zero for j in range(3)) for i in range(3))
    upper, v = jax.lax.fori_loop(0, sweeps, sweep, (tuple(a[i][j] for i, j in keys), v0))
    a = dict(zip(keys, upper))
    return [a[(0, 0)], a[(1, 1)], a[(2, 2)]], [list(row) for row in v]


def _dot(x, y):
    return x[0] * y[0] + x[1] * y[1] + x[2] * y[2]


def _cross(x, y):
    return [x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0]]


def _fit_components(m):
    scale = jnp.maximum(jnp.max(jnp.stack([jnp.abs(m[i][j]) for i in range(3) for j in range(3)]), 0), 0)
    safe = jnp.where(scale > 0, scale, 1.0)
    inv = 1.0 / safe
    m = [[m[i][j] * inv for j in range(3)] for i in range(3)]
    b = [[sum(m[k][i] * m[k][j] for k in range(3)) for j in range(3)] for i in range(3)]  # SᵀS
    lam, V = _jacobi_eigh(b, sweeps=5 if m[0][0].dtype == jnp.float32 else 7)
    l0, l1, l2 = lam
    i_max = jnp.where((l0 >= l1) & (l0 >= l2), 0, jnp.where(l1 >= l2, 1, 2))
    i_min = jnp.where((l0 < l1) & (l0 < l2), 0, jnp.where(l1 < l2, 1, 2))
    i_mid = 3 - i_max - i_min
    pick = lambda idx: [jnp.where(idx == 0, V[r][0], jnp.where(idx == 1, V[r][1], V[r][2])) for r in range(3)]
    v1, v2 = pick(i_max), pick(i_mid)
    n1 = jax.lax.rsqrt(_dot(v1, v1))
    v1 = [x * n1 for x in v1]
    d12 = _dot(v1, v2)
    v2 = [y - d12 * x for x, y in zip(v1, v2)]
    n2 = jax.lax.rsqrt(_dot(v2, v2))
    v2 = [x * n2 for x in v2]
    v3 = _cross(v1, v2)
    mv = lambda x: [m[r][0] * x[0] + m[r][1] * x[1] + m[r][2] * x[2] for r in range(3)]
    u1 = mv(v1)
    s1 = jnp.sqrt(_dot(u1, u1))
    u1 = [x / jnp.where(s1 > 0, s1, 1.0) for x in u1]
    u2 = mv(v2)
    d = _dot(u1, u2)
    u2 = [y - d * x for x, y in zip(u1, u2)]
    s2 = jnp.sqrt(_dot(u2, u2))
    u2 = [x / jnp.where(s2 > 0, s2, 1.0) for x in u2]
    u3 = _cross(u1, u2)
    s3 = _dot(u3, mv(v3))  # signed: negative when det S < 0
    R = [[v1[i] * u1[j] + v2[i] * u2[j] + v3[i] * u3[j] for j in range(3)] for i in range(3)]
    return R, (u1, u2, u3), (s1 * scale, s2 * scale, s3 * scale), (v1, v2, v3)


def _fit_svd(S):
    """Rotation R maximising tr(R S), with U (rotation), signed singular values and V (rotation)
    such that S = U diag(sig) Vᵀ and R = V Uᵀ; all as (..., 3, 3) / (..., 3) arrays.

    V comes from the eigenvectors of SᵀS (sorted by eigenvalue), u_i = S v_i / σ_i for the two
    largest, u3 = u1 × u2 and v3 = v1 × v2: R = V Uᵀ is then the optimal proper rotation whether
    det S is positive or negative (σ3 carries the sign), and rank-2 S is fine.
    """
    m = [[S[..., i, j] for j in range(3)] for i in range(3)]
    Rc, u, sig, v = _fit_components(m)
    st = lambda rows: jnp.stack([jnp.stack(r, -1) for r in rows], -2)
    R = st(Rc)
    U = st([[u[k][i] for k in range(3)] for i in range(3)])
    Vm = st([[v[k][i] for k in range(3)] for i in range(3)])
    return R, U, jnp.stack(sig, -1), Vm


@jax.custom_jvp
def fit_rotations(S: Float[Array, "... 3 3"]) -> Float[Array, "... 3 3"]:
    """Best-fit rotations ``R = argmax_{R ∈ SO(3)} tr(R S)`` for a batch of 3x3 covariances.

    With S = Σ_j w_j e_j e'_jᵀ (rest edges e, deformed edges e'), R minimises
    Σ_j w_j |e'_j - R e_j|². Needs rank(S) >= 2 (true for any vertex of a non-degenerate mesh).
    """
    return _fit_svd(S)[0]


@fit_rotations.defjvp
def _fit_rotations_jvp(primals, tangents):
    (S,), (dS,) = primals, tangents
    R, U, sig, V = _fit_svd(S)
    # R = polar factor of A = Sᵀ = V Σ Uᵀ;  dR = V X Uᵀ with X_ij = (F_ij - F_ji) / (σ_i + σ_j),
    # F = Vᵀ dA U (the signed σ3 handles the reflection-excluded case)
    F = jnp.einsum("...ji,...kj,...kl->...il", V, dS, U)  # Vᵀ dSᵀ U
    denom = sig[..., :, None] + sig[..., None, :]
    eps = 1e-12 * jnp.max(jnp.abs(sig), -1)[..., None, None] + jnp.finfo(S.dtype).tiny
    X = (F - jnp.swapaxes(F, -1, -2)) / jnp.where(jnp.abs(denom) > eps, denom, eps)
    dR = jnp.einsum("...ij,...jk,...lk->...il", V, X, U)
    return R, dR
