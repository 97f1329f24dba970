"""Multi-resolution hash encoding (Müller et al. 2022, "Instant Neural Graphics Primitives").

Notation (paper §3):
    L   number of levels (``n_levels``), l = 0 .. L-1
    F   features per level (``n_features_per_level``)
    T   hash table size per level, 2^``log2_hashmap_size``
    N_l grid resolution of level l; as in tiny-cuda-nn, ``s_l = base * b^l - 1`` and
        ``N_l = ceil(s_l) + 1`` with b = ``per_level_scale`` (eq. 2-3)
    x   input point in [0, 1]^3; the level-l lattice position is ``x * s_l + 0.5``

Levels whose dense grid (N_l^3 entries) fits in T are stored densely (index = x + N y + N^2 z);
the others are hashed with the Instant-NGP spatial hash (eq. 4) with primes
(1, 2654435761, 805459861). Features of the 8 corners are blended trilinearly.

The table of all levels is one (sum_l T_l, F) array (``params['table']``); level l owns the rows
``offsets[l] : offsets[l+1]``. The encoding is differentiable w.r.t. both the table and the input
points (analytic normals need d/dx), to any order in reverse mode. The default backward is
memory-lean (a custom VJP that recomputes indices and weights); see ``hash_encode``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Tuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from sculptjax.errors import ConfigError

__all__ = ["HashEncodingConfig", "hash_encoding_layout", "init_hash_encoding", "hash_encode"]

_PRIMES = (1, 2654435761, 805459861)
# levels evaluated side by side per scan iteration in the lean path: 1 is the least memory; 2 lets
# XLA:CPU overlap two levels (2^18 points, official config: 91 vs 67 MiB, ~17 % faster)
_LEVELS_AT_ONCE = 2


@dataclasses.dataclass(frozen=True)
class HashEncodingConfig:
    """Hash-grid hyper-parameters (defaults: the official Image Sculpting / threestudio zero123 run)."""

    n_levels: int = 16
    n_features_per_level: int = 2
    log2_hashmap_size: int = 19
    base_resolution: int = 16
    per_level_scale: float = 1.447269
    init_scale: float = 1e-4  # tiny-cuda-nn initialises the table uniformly in [-1e-4, 1e-4]

    def __post_init__(self):
        if self.n_levels < 1 or self.n_features_per_level < 1:
            raise ConfigError("hash encoding: n_levels and n_features_per_level must be >= 1")
        if not (4 <= self.log2_hashmap_size <= 26):
            raise ConfigError(f"hash encoding: log2_hashmap_size must be in 4..26, got {self.log2_hashmap_size}")
        if self.base_resolution < 2 or self.per_level_scale < 1.0:
            raise ConfigError("hash encoding: need base_resolution >= 2 and per_level_scale >= 1")

    @property
    def n_output_dims(self) -> int:
        return self.n_levels * self.n_features_per_level


@dataclasses.dataclass(frozen=True)
class _Level:
    scale: float      # s_l
    resolution: int   # N_l
    size: int         # rows of the table owned by this level
    offset: int       # first row
    dense: bool


def hash_encoding_layout(cfg: HashEncodingConfig) -> Tuple[_Level, ...]:
    """Per-level scale, resolution, table size, offset and dense/hashed flag (static metadata)."""
    levels, offset = [], 0
    t_max = 2 ** cfg.log2_hashmap_size
    for l in range(cfg.n_levels):
        scale = math.exp2(l * math.log2(cfg.per_level_scale)) * cfg.base_resolution - 1.0
        res = int(math.ceil(scale)) + 1
        dense_size = res ** 3
        size = min(((dense_size + 7) // 8) * 8, t_max)  # tcnn aligns level sizes to 8
        levels.append(_Level(scale, res, size, offset, dense_size <= size))
        offset += size
    return tuple(levels)


def init_hash_encoding(key, cfg: HashEncodingConfig) -> Float[Array, "R F"]:
    """The hash table, (sum of level sizes, F) float32, uniform in ±``init_scale``."""
    rows = sum(lv.size for lv in hash_encoding_layout(cfg))
    return jax.random.uniform(key, (rows, cfg.n_features_per_level), jnp.float32,
                              -cfg.init_scale, cfg.init_scale)


def _corner_offsets() -> np.ndarray:
    # (8, 3) with bit k of corner c selecting +1 along axis k
    return np.array([[(c >> k) & 1 for k in range(3)] for c in range(8)], np.uint32)


def _corner_rows(x: Float[Array, "N 3"], scale, res, size, dense):
    """Corner rows (N, 8) int32 into one level's table and the fractional position (N, 3).

    ``scale`` (s_l), ``res`` (N_l), ``size`` (T_l) are scalars; ``dense`` is a Python bool (one
    index formula is built) or a traced bool (both are, and one is selected: the scanned path).
    """
    pos = x * scale + jnp.float32(0.5)
    cell = jnp.floor(pos)
    frac = pos - cell                                     # (N, 3), carries d/dx
    cell_u = cell.astype(jnp.int32).astype(jnp.uint32)    # inputs are clamped to [0,1]: cell >= 0
    corners = cell_u[:, None, :] + jnp.asarray(_corner_offsets())[None]   # (N, 8, 3)

    def lin():   # dense storage: x + N y + N^2 z
        return corners[..., 0] + corners[..., 1] * res + corners[..., 2] * (res * res)

    def hashed():  # Instant-NGP eq. 4
        return ((corners[..., 0] * jnp.uint32(_PRIMES[0])) ^ (corners[..., 1] * jnp.uint32(_PRIMES[1]))
                ^ (corners[..., 2] * jnp.uint32(_PRIMES[2])))

    if isinstance(dense, bool):
        idx = lin() if dense else hashed()
    else:
        idx = jnp.where(dense, lin(), hashed())
    return (idx % size).astype(jnp.int32), frac


def _level_corners(x: Float[Array, "N 3"], lv: _Level):
    """``_corner_rows`` of a static level (rows local to the level's table)."""
    return _corner_rows(x, jnp.float32(lv.scale), jnp.uint32(lv.resolution), jnp.uint32(lv.size), lv.dense)


def _trilinear_factors(frac: Float[Array, "N 3"]) -> Float[Array, "N 8 3"]:
    # factor k of corner c: frac_k if bit k of c is set, else 1 - frac_k
    bits = jnp.asarray(_corner_offsets(), jnp.float32)     # (8, 3)
    return jnp.where(bits[None] > 0, frac[:, None, :], 1.0 - frac[:, None, :])


def _level_encode(table_l: Float[Array, "S F"], x: Float[Array, "N 3"], lv: _Level) -> Float[Array, "N F"]:
    idx, frac = _level_corners(x, lv)
    w = jnp.prod(_trilinear_factors(frac), axis=-1)       # (N, 8) trilinear weights
    feats = jnp.take(table_l, idx, axis=0)                # (N, 8, F)
    return jnp.einsum("nc,ncf->nf", w, feats)


def _encode_plain(table, x, layout):
    outs = []
    for lv in layout:
        table_l = jax.lax.dynamic_slice_in_dim(table, lv.offset, lv.size, axis=0)
        outs.append(_level_encode(table_l, x, lv))
    return jnp.concatenate(outs, axis=-1)


def _layout_arrays(layout) -> Tuple[Array, ...]:
    """Per-level scale, resolution, size, offset, dense flag as (L,) arrays (scan over levels)."""
    return (jnp.asarray([lv.scale for lv in layout], jnp.float32),
            jnp.asarray([lv.resolution for lv in layout], jnp.uint32),
            jnp.asarray([lv.size for lv in layout], jnp.uint32),
            jnp.asarray([lv.offset for lv in layout], jnp.int32),
            jnp.asarray([lv.dense for lv in layout], bool))


def _scanned_rows(x, level):
    """Global table rows (N, 8) and trilinear factors (N, 8, 3) of one level given as traced values."""
    scale, res, size, offset, dense = level
    idx, frac = _corner_rows(x, scale, res, size, dense)
    return idx + offset, _trilinear_factors(frac)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def _encode_lean(table, x, layout):
    return _encode_lean_fwd(table, x, layout)[0]


def _encode_lean_fwd(table, x, layout):
    # one level at a time (lax.scan): the temporaries of a single level are alive at once, and the
    # residuals are the inputs only; corner rows and weights are recomputed in the backward pass
    def level(_, lvl):
        idx, fac = _scanned_rows(x, lvl)
        return None, jnp.einsum("nc,ncf->nf", jnp.prod(fac, axis=-1), jnp.take(table, idx, axis=0))

    _, out = jax.lax.scan(level, None, _layout_arrays(layout), unroll=_LEVELS_AT_ONCE)   # (L, N, F)
    n = x.shape[0]
    return jnp.transpose(out, (1, 0, 2)).reshape(n, -1), (table, x)


def _encode_lean_bwd(layout, res, g):
    """Cotangents of the table (scatter-add of w·g) and of x (d w / d x · <feats, g>).

    Written with differentiable ops, so reverse-over-reverse (analytic-normal losses) works.
    """
    table, x = res
    n, n_feat = x.shape[0], table.shape[1]
    eye = jnp.eye(3, dtype=bool)
    sign = jnp.where(jnp.asarray(_corner_offsets(), jnp.float32) > 0, 1.0, -1.0)   # d factor_k / d frac_k
    g_levels = jnp.transpose(g.reshape(n, len(layout), n_feat), (1, 0, 2))          # (L, N, F)

    def level(carry, inputs):
        d_table, d_x = carry
        lvl, g_l = inputs
        idx, fac = _scanned_rows(x, lvl)
        w = jnp.prod(fac, axis=-1)
        d_table = d_table.at[idx.reshape(-1)].add((w[..., None] * g_l[:, None, :]).reshape(-1, n_feat))
        # d w_c / d frac_k = sign_ck * prod_{j != k} fac_cj
        others = jnp.prod(jnp.where(eye[None, None], 1.0, fac[:, :, None, :]), axis=-1)   # (N, 8, 3)
        s = jnp.einsum("ncf,nf->nc", jnp.take(table, idx, axis=0), g_l)                  # (N, 8)
        d_x = d_x + lvl[0] * jnp.einsum("nc,nck->nk", s, sign[None] * others)
        return (d_table, d_x), None

    (d_table, d_x), _ = jax.lax.scan(level, (jnp.zeros_like(table), jnp.zeros_like(x)),
                                     (_layout_arrays(layout), g_levels), unroll=_LEVELS_AT_ONCE)
    return d_table, d_x


_encode_lean.defvjp(_encode_lean_fwd, _encode_lean_bwd)


def hash_encode(table: Float[Array, "R F"], x: Float[Array, "N 3"], cfg: HashEncodingConfig,
                lean: bool = True) -> Float[Array, "N LF"]:
    """Encode points x in [0, 1]^3 (clamped) to (N, L·F) features, level-major (level 0 first).

    ``lean=True`` (default): a custom VJP that keeps only the inputs for the backward pass and
    recomputes corner rows and weights there, instead of storing (N, 8) rows, weights and gathered
    features per level as plain autodiff does (memory in benchmarks/nerf.py). Reverse-mode to any
    order; forward-mode (jvp) needs ``lean=False``.
    """
    x = jnp.clip(x, 0.0, 1.0)
    layout = hash_encoding_layout(cfg)
    return _encode_lean(table, x, layout) if lean else _encode_plain(table, x, layout)
