"""As-rigid-as-possible deformation (Sorkine & Alexa 2007) with libigl's spokes-and-rims energy.

Notation: V vertices p (rest) and x (deformed), F faces, B handles (hard constraints), N = V - B
free vertices. ``C[f, e] = ½ cot θ_{f,e}`` (``geometry.cotangent_weights``), edge e of face f runs
from corner s to corner d (libigl's order (1,2), (2,0), (0,1)). Spokes-and-rims energy (Chao et al.
2010; libigl's ``ARAP_ENERGY_TYPE_SPOKES_AND_RIMS``): every edge of a face is measured against the
rotations of all three corners of that face,

    E(x, R) = Σ_f Σ_e C_fe Σ_{k ∈ f} | (x_s - x_d) - R_k (p_s - p_d) |².

Local step (eq. 6 of Sorkine & Alexa): R_k = argmax tr(R S_k), S_k = Σ_{f ∋ k} Σ_e C_fe e_fe e'_feᵀ.
Global step (eq. 9): ``-L_ff x_f = (K R)_f + L_fb x_b`` with the cotangent Laplacian L and
``(K R)_s = Σ_{f, e=(s,d)} C_fe / 3 · (Σ_{k∈f} R_k) (p_s - p_d)`` (minus at d) — exactly libigl's
``arap_rhs`` / ``min_quad_with_fixed`` system.

Design: ``arap_precompute`` (host) builds the cotangent weights and an LU factorisation of the
SPD matrix -L_ff (SuperLU, COLAMD ordering: sparse, where a dense Cholesky would need memory
quadratic in the vertex count). ``arap_solve`` runs the iteration as an ``optimistix.fixed_point`` of
x_f ↦ global(local(x_f)) under ``jax.jit``. The global solve is a ``jax.lax.custom_linear_solve``
whose solve calls the host factorisation through ``jax.pure_callback`` (symmetric, so it is its
own transpose: forward and reverse mode both work), and optimistix's ``ImplicitAdjoint``
differentiates the fixed point with respect to the handle targets by the implicit function
theorem — exact at convergence.
"""

from __future__ import annotations

import collections
import hashlib
import threading
from typing import Callable, NamedTuple, Optional

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from flax import struct
from jaxtyping import Array, Float, Int

from sculptjax.core.arrays import device_array
from sculptjax.core.mesh import validate_faces
from sculptjax.deform.rotations import fit_rotations
from sculptjax.errors import InputError, NumericalError
from sculptjax.geometry.cotangent_laplacian import (EDGE_CORNERS, cotangent_weights, cotangent_weights_numpy,
                                                    laplacian_apply, laplacian_from_weights_scipy)

__all__ = ["ArapData", "ArapResult", "arap", "arap_precompute", "arap_solve", "arap_energy", "check_handles",
           "arap_rotations"]


# ------------------------------------------------------------------------ host factorisations
class _FactorCache:
    """Content-addressed memo of SuperLU factors of -L_ff (a pure cache: it never changes a result).

    The jitted solve passes the matrix itself (CSR arrays) to the host; the cache avoids
    re-factorising the same matrix every iteration. Keys are digests of the arrays the callback
    receives; ``arap_precompute`` primes the entry with a float64 factorisation.
    """

    def __init__(self, size: int = 8):
        self._d: "collections.OrderedDict[bytes, object]" = collections.OrderedDict()
        self._size = size
        self._lock = threading.Lock()

    @staticmethod
    def key(*arrays) -> bytes:
        h = hashlib.blake2b(digest_size=16)
        for a in arrays:
            a = np.ascontiguousarray(a)
            h.update(str((a.dtype, a.shape)).encode())
            h.update(a.data)
        return h.digest()

    def get(self, k):
        with self._lock:
            if k in self._d:
                self._d.move_to_end(k)
                return self._d[k]
        return None

    def put(self, k, v):
        with self._lock:
            self._d[k] = v
            self._d.move_to_end(k)
            while len(self._d) > self._size:
                self._d.popitem(last=False)


_FACTORS = _FactorCache()


def _factor(csr: sp.csr_matrix):
    try:
        # SPD matrix: symmetric mode with diagonal pivots is faster than plain COLAMD LU
        return sla.splu(csr.tocsc(), permc_spec="COLAMD", diag_pivot_thresh=0.0,
                        options=dict(SymmetricMode=True))
    except RuntimeError as e:  # exactly singular: a free component with no handle
        raise NumericalError(
            f"ARAP system is singular ({e}); every connected component of the mesh needs at least "
            "one handle vertex") from None


def _host_solve(data, indices, indptr, rhs):
    data, indices, indptr, rhs = (np.asarray(a) for a in (data, indices, indptr, rhs))
    k = _FACTORS.key(data, indices, indptr)
    lu = _FACTORS.get(k)
    if lu is None:
        n = indptr.shape[0] - 1
        lu = _factor(sp.csr_matrix((data.astype(np.float64), indices, indptr), shape=(n, n)))
        _FACTORS.put(k, lu)
    return lu.solve(rhs.astype(np.float64)).astype(rhs.dtype)


# ------------------------------------------------------------------------ pytrees
@struct.dataclass
class ArapData:
    """Precomputed, reusable ARAP data (from ``arap_precompute``); user parameters live elsewhere.

    Fields: rest (V, 3) rest positions; faces (F, 3); cot (F, 3) half cotangents C; handle_ids
    (B,); free_ids (N,); A_data / A_indices / A_indptr: CSR of the SPD matrix -L_ff (N, N); and
    the gather tables of the struct-of-arrays iteration (see the field comments).
    """

    rest: Float[Array, "V 3"]
    faces: Int[Array, "F 3"]
    cot: Float[Array, "F 3"]
    handle_ids: Int[Array, "B"]
    free_ids: Int[Array, "N"]
    A_data: Float[Array, "nnz"]
    A_indices: Int[Array, "nnz"]
    A_indptr: Int[Array, "N1"]
    # struct-of-arrays layout of the hot loop, vertices reordered as [free..., handles...]
    inv_order: Int[Array, "V"]  # position of each original vertex in that order
    faces_p: Int[Array, "F 3"]  # faces in that order
    edges_rest: Float[Array, "3 3 F"]  # rest edge vectors: [edge e][component][face]
    inc: Int[Array, "V D"]  # (face * 3 + corner) incident to each reordered vertex, padded with 3F
    lfb_rows: Int[Array, "K"]  # L[free, handle] entries (row among the free, column among handles)
    lfb_cols: Int[Array, "K"]
    lfb_vals: Float[Array, "K"]


class ArapResult(NamedTuple):
    """vertices (V, 3) deformed positions; energy () spokes-and-rims energy at those vertices with
    their best-fit rotations; iterations () number of local/global iterations run."""

    vertices: Float[Array, "V 3"]
    energy: Float[Array, ""]
    iterations: Int[Array, ""]


def check_handles(handle_ids, num_vertices: int) -> np.ndarray:
    """Validated (B,) int32 handle ids: 1-D, integer, in range, distinct, not every vertex."""
    h = np.asarray(handle_ids)
    if h.ndim != 1 or h.size == 0:
        raise InputError(f"handle_ids must be a non-empty 1-D list of vertex indices, got shape {h.shape}")
    if not np.issubdtype(h.dtype, np.integer):
        raise InputError(f"handle_ids must be integers, got dtype {h.dtype}")
    bad = np.nonzero((h < 0) | (h >= num_vertices))[0]
    if bad.size:
        raise InputError(f"handle_ids[{int(bad[0])}] = {int(h[bad[0]])} is outside 0..{num_vertices - 1}")
    if len(np.unique(h)) != len(h):
        raise InputError("handle_ids contain repeated vertices; list each handle once")
    if len(h) == num_vertices:
        raise InputError("every vertex is a handle: nothing is left for ARAP to solve")
    return h.astype(np.int32)


def arap_precompute(vertices: Float[Array, "V 3"], faces: Int[Array, "F 3"], handle_ids: Int[Array, "B"]) -> ArapData:
    """Cotangent weights and the factorised global-step matrix (libigl's ``arap_precomputation``).

    Runs on the host (numpy/scipy); the arrays it returns have ``vertices``' float dtype.
    """
    v = np.asarray(vertices)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(f"vertices must have shape (V, 3), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise InputError("vertices contain NaN or inf")
    f = validate_faces(faces, v.shape[0])
    h = check_handles(handle_ids, v.shape[0])
    dtype = jax.dtypes.canonicalize_dtype(v.dtype) if np.issubdtype(v.dtype, np.floating) else jnp.float32
    v64 = v.astype(np.float64)
    f64 = f.astype(np.int64)
    cot = cotangent_weights_numpy(v64, f64)
    L = laplacian_from_weights_scipy(cot, f64, v.shape[0])
    is_free = np.ones(v.shape[0], bool)
    is_free[h] = False
    free = np.nonzero(is_free)[0].astype(np.int32)
    A = L[free][:, free]
    A = (-A).tocsr()
    A.sum_duplicates()
    A.sort_indices()
    data = np.asarray(A.data, dtype=np.dtype(dtype))
    indices = A.indices.astype(np.int32)
    indptr = A.indptr.astype(np.int32)
    lu = _factor(A)
    _FACTORS.put(_FACTORS.key(data, indices, indptr), lu)
    # struct-of-arrays tables
    nv, nf = v.shape[0], f.shape[0]
    order = np.concatenate([free, h]).astype(np.int64)
    inv_order = np.empty(nv, np.int64)
    inv_order[order] = np.arange(nv)
    fp = inv_order[f64]
    p = v64[f64]
    er = np.stack([(p[:, EDGE_CORNERS[e, 0]] - p[:, EDGE_CORNERS[e, 1]]).T for e in range(3)])  # 3 3 F
    corner_v = fp.reshape(-1)
    deg = np.bincount(corner_v, minlength=nv)
    srt = np.argsort(corner_v, kind="stable")
    slot = np.arange(3 * nf) - np.repeat(np.concatenate([[0], np.cumsum(deg)[:-1]]), deg)
    inc = np.full((nv, max(int(deg.max()), 1)), 3 * nf, np.int64)
    inc[corner_v[srt], slot] = srt
    Lfb = L[free][:, h].tocoo()
    d, i32 = device_array, lambda a: device_array(a, jnp.int32)  # noqa: E731 (compile nothing)
    return ArapData(d(v, dtype), d(f), d(cot, dtype), d(h), d(free), d(data), d(indices), d(indptr),
                    i32(inv_order), i32(fp), d(er, dtype), i32(inc), i32(Lfb.row), i32(Lfb.col),
                    d(Lfb.data, dtype))


# ------------------------------------------------------------------------ local / global steps
def _edge_vectors(x, faces):
    p = x[faces]  # F 3 3
    return jnp.stack([p[:, EDGE_CORNERS[e, 0]] - p[:, EDGE_CORNERS[e, 1]] for e in range(3)], 1)  # F 3(e) 3


def arap_rotations(rest, deformed, faces, cot) -> Float[Array, "V 3 3"]:
    """Local step: best-fit rotation per vertex for the spokes-and-rims covariance S_k."""
    er = _edge_vectors(rest, faces)
    ed = _edge_vectors(deformed, faces)
    Sf = jnp.einsum("fe,fei,fej->fij", cot.astype(rest.dtype), er, ed)  # per-face sum over its edges
    S = jax.ops.segment_sum(jnp.repeat(Sf, 3, axis=0), faces.reshape(-1), rest.shape[0])
    return fit_rotations(S)


def arap_energy(rest: Float[Array, "V 3"], deformed: Float[Array, "V 3"], faces: Int[Array, "F 3"],
                cot: Optional[Float[Array, "F 3"]] = None, rotations=None) -> Float[Array, ""]:
    """Spokes-and-rims ARAP energy (module docstring); rotations default to the best fit."""
    if cot is None:
        cot = cotangent_weights(rest, faces)
    cot = cot.astype(rest.dtype)
    R = arap_rotations(rest, deformed, faces, cot) if rotations is None else rotations
    er = _edge_vectors(rest, faces)
    ed = _edge_vectors(deformed, faces)
    Rf = R[faces]  # F 3(k) 3 3
    r = ed[:, :, None, :] - jnp.einsum("fkij,fej->feki", Rf, er)  # F e k 3
    return jnp.sum(cot[:, :, None] * jnp.sum(r * r, -1))


def _global_solve(data: ArapData, b):
    """Solve (-L_ff) y = b for (N, 3) b: host LU via pure_callback, differentiable linear solve."""
    n = data.rest.shape[0]

    def matvec(y):  # -L_ff y, for the solve's derivatives
        x = jnp.zeros((n, 3), y.dtype).at[data.free_ids].set(y)
        return -laplacian_apply(data.cot, data.faces, x)[data.free_ids]

    def solve(_, rhs):
        return jax.pure_callback(_host_solve, jax.ShapeDtypeStruct(rhs.shape, rhs.dtype),
                                 data.A_data, data.A_indices, data.A_indptr, rhs,
                                 vmap_method="sequential")

    return jax.lax.custom_linear_solve(matvec, b, solve, symmetric=True)


def _soa_step_parts(data: ArapData, y, targets):
    """Reordered SoA positions (3, V) and per-corner deformed edges [e][comp] (F,)."""
    xT = jnp.concatenate([y, targets.astype(y.dtype)], 0).T  # 3 V, order [free, handles]
    px = [xT[:, data.faces_p[:, c]] for c in range(3)]  # corner c: 3 F
    ed = [px[int(EDGE_CORNERS[e, 0])] - px[int(EDGE_CORNERS[e, 1])] for e in range(3)]
    return ed


def _soa_rotations(data: ArapData, ed):
    """Local step in SoA form: best-fit rotations of the reordered vertices, (V, 3, 3)."""
    er = data.edges_rest.astype(ed[0].dtype)
    cot = data.cot.astype(ed[0].dtype)
    Sf = jnp.stack([sum(cot[:, e] * er[e, i] * ed[e][j] for e in range(3)) for i in range(3) for j in range(3)])
    Sc = jnp.concatenate([jnp.repeat(Sf, 3, axis=1), jnp.zeros((9, 1), Sf.dtype)], 1)  # 9 (3F+1)
    S = Sc[:, data.inc].sum(-1)  # 9 V
    return fit_rotations(S.T.reshape(-1, 3, 3))


def _soa_rhs(data: ArapData, R, targets):
    """(K R + L_fb x_b) restricted to the free vertices, (N, 3)."""
    dt = R.dtype
    er = data.edges_rest.astype(dt)
    cot = data.cot.astype(dt)
    Rc = R.reshape(-1, 9).T  # 9 V
    Rsum = Rc[:, data.faces_p[:, 0]] + Rc[:, data.faces_p[:, 1]] + Rc[:, data.faces_p[:, 2]]  # 9 F
    val = [jnp.stack([(cot[:, e] / 3.0) * sum(Rsum[3 * i + j] * er[e, j] for j in range(3)) for i in range(3)])
           for e in range(3)]  # [e] 3 F
    # corner c is the source of edge (c + 2) % 3 and the destination of edge (c + 1) % 3
    corner = jnp.stack([val[(c + 2) % 3] - val[(c + 1) % 3] for c in range(3)], -1)  # 3 F 3
    cc = jnp.concatenate([corner.reshape(3, -1), jnp.zeros((3, 1), dt)], 1)
    n = data.free_ids.shape[0]
    b = cc[:, data.inc[:n]].sum(-1).T  # N 3
    lfb = jax.ops.segment_sum(data.lfb_vals.astype(dt)[:, None] * targets.astype(dt)[data.lfb_cols],
                              data.lfb_rows, n)
    return b + lfb


def _step(y, args):
    data, targets = args
    ed = _soa_step_parts(data, y, targets)
    R = _soa_rotations(data, ed)
    return _global_solve(data, _soa_rhs(data, R, targets))


def _soa_energy(data: ArapData, y, targets):
    ed = _soa_step_parts(data, y, targets)
    R = _soa_rotations(data, ed).reshape(-1, 9).T  # 9 V
    er = data.edges_rest.astype(y.dtype)
    cot = data.cot.astype(y.dtype)
    total = jnp.zeros((), y.dtype)
    for k in range(3):
        Rk = R[:, data.faces_p[:, k]]  # 9 F
        for e in range(3):
            r = [ed[e][i] - sum(Rk[3 * i + j] * er[e, j] for j in range(3)) for i in range(3)]
            total = total + jnp.sum(cot[:, e] * (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]))
    return total


def _make_adjoint():
    # matrix-free: (I - ∂f/∂y) is never materialised (a dense LU of the (3N)² Jacobian would need
    # 3N Jacobian-vector products, each with a host solve); GMRES needs a few tens.
    gmres = lx.GMRES(rtol=1e-5, atol=1e-7, restart=100, stagnation_iters=200, max_steps=1000)
    return optx.ImplicitAdjoint(linear_solver=gmres)


class _State(NamedTuple):
    error: Float[Array, ""]  # max |y_{n+1} - y_n| / tol of the last step (inf before the first)
    steps: Int[Array, ""]


class _FixedPoint(optx.AbstractFixedPointSolver):
    """``optx.FixedPointIteration`` (absolute tolerance, max norm) whose tolerance and step limit are
    traced: one compiled solve serves every ``max_iters`` and ``tol``. ``optx.fixed_point`` wants
    its ``max_steps`` as a Python int, so the limit is part of the termination test instead."""

    atol: Float[Array, ""]
    max_iters: Int[Array, ""]
    rtol: float = 0.0
    norm: Callable = optx.max_norm

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        return _State(jnp.array(jnp.inf, y.dtype), jnp.array(0, jnp.int32))

    def step(self, fn, y, args, options, state, tags):
        new_y, aux = fn(y, args)
        # tol = 0 divides by zero: inf (or nan once converged exactly), never below 1
        error = self.norm((y - new_y) / self.atol.astype(y.dtype))
        return new_y, _State(error, state.steps + 1), aux

    def terminate(self, fn, y, args, options, state, tags):
        return (state.error < 1) | (state.steps >= self.max_iters), optx.RESULTS.successful

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        return y, aux, {}


@eqx.filter_jit
def _solve_jit(data: ArapData, targets, init, max_iters, tol):
    y0 = init[data.free_ids]
    sol = optx.fixed_point(_step, _FixedPoint(tol, max_iters), y0, args=(data, targets), max_steps=None,
                           adjoint=_make_adjoint(), throw=False)
    xp = jnp.concatenate([sol.value, targets.astype(sol.value.dtype)], 0)
    x = xp[data.inv_order]
    energy = _soa_energy(data, sol.value, targets)
    return ArapResult(x, energy, sol.stats["num_steps"])


def arap_solve(data: ArapData, handle_targets: Float[Array, "B 3"], *, max_iters: int = 10,
               tol: float = 1e-6, init: Optional[Float[Array, "V 3"]] = None) -> ArapResult:
    """Run up to ``max_iters`` local/global iterations (libigl's ``arap_solve``).

    Stops early when no free vertex moves more than ``tol`` (world units) in one iteration; pass
    ``tol=0`` to run exactly ``max_iters``. ``init`` defaults to the rest shape; the handles are
    snapped to their targets before the first local step, as libigl does.
    Differentiable in ``handle_targets`` (implicit differentiation of the fixed point).
    float64 needs ``jax.config.update("jax_enable_x64", True)``: the host solve runs on a
    callback thread, which does not see a ``with jax.enable_x64():`` context.
    """
    B = data.handle_ids.shape[0]
    tgt = jnp.asarray(handle_targets)
    if tgt.shape != (B, 3):
        raise InputError(f"handle_targets must have shape ({B}, 3) for {B} handles, got {tgt.shape}")
    if not isinstance(tgt, jax.core.Tracer) and not np.isfinite(np.asarray(tgt)).all():
        raise InputError("handle_targets contain NaN or inf")
    if int(max_iters) < 1:
        raise InputError(f"max_iters must be at least 1, got {max_iters}")
    if not (float(tol) >= 0.0):
        raise InputError(f"tol must be a non-negative distance, got {tol}")
    dt = data.rest.dtype
    if init is None:
        init = data.rest
    init = jnp.asarray(init, dt)
    if init.shape != data.rest.shape:
        raise InputError(f"init must have shape {data.rest.shape}, got {init.shape}")
    # traced, not static: new values reuse the compiled solve
    return _solve_jit(data, tgt.astype(dt), init, jnp.asarray(int(max_iters), jnp.int32), jnp.asarray(float(tol), dt))


def arap(vertices: Float[Array, "V 3"], faces: Int[Array, "F 3"], handle_ids: Int[Array, "B"],
         handle_targets: Float[Array, "B 3"], *, max_iters: int = 10, tol: float = 1e-6,
         init: Optional[Float[Array, "V 3"]] = None) -> ArapResult:
    """ARAP deformation of a mesh with hard handle constraints: precompute, then solve.

    vertices (V, 3) rest shape; faces (F, 3); handle_ids (B,) vertex indices (concrete);
    handle_targets (B, 3) where the handles go (may be traced: the result is differentiable in it).
    Returns ``ArapResult(vertices (V, 3), energy (), iterations ())``. See ``arap_solve``.
    """
    data = arap_precompute(vertices, faces, handle_ids)
    return arap_solve(data, handle_targets, max_iters=max_iters, tol=tol, init=init)
