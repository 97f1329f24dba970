"""ARAP: sculptjax (optimistix fixed point, host SuperLU) vs libigl, side by side in one run.

Workload: ``trimesh.creation.icosphere(subdivisions=5)`` (10,242 vertices), 20 handles
(seeded), targets = rest + a smooth displacement, precompute + 10 iterations from the rest shape
with handles snapped (libigl's start). Both energies are evaluated with the same spokes-and-rims
function. Run: ``python -m benchmarks.arap [--repeats 7]``.
"""

from __future__ import annotations

import argparse
import time

import igl
import jax
import jax.numpy as jnp
import numpy as np
import trimesh
from benchmarks.timing import median_time

from sculptjax.deform.arap import arap_energy, arap_precompute, arap_solve


def _workload(seed: int = 0):
    m = trimesh.creation.icosphere(subdivisions=5)
    V = np.asarray(m.vertices, np.float64)
    F = np.asarray(m.faces, np.int64)
    rng = np.random.default_rng(seed)
    b = rng.choice(len(V), 20, replace=False).astype(np.int32)
    # pull the handles up/out smoothly (a stretch along z plus a twist) so the solve has work to do
    p = V[b]
    ang = 0.6 * p[:, 2]
    c, s = np.cos(ang), np.sin(ang)
    bc = np.stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1], 1.3 * p[:, 2]], 1)
    return V, F, b, bc


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    V, F, b, bc = _workload()
    U0 = V.copy()
    U0[b] = bc

    # ---- libigl
    def igl_pre():
        d = igl.ARAPData()
        d.max_iter = 10
        d.energy = igl.ARAP_ENERGY_TYPE_SPOKES_AND_RIMS
        igl.arap_precomputation(V, F, 3, b, d)
        return d

    d_igl = igl_pre()
    U_igl = igl.arap_solve(bc, d_igl, U0)
    t_igl_pre = median_time(igl_pre, args.repeats)
    t_igl_solve = median_time(lambda: igl.arap_solve(bc, d_igl, U0), args.repeats)

    # ---- sculptjax (float32, after compilation)
    V32, bc32 = jnp.asarray(V, jnp.float32), jnp.asarray(bc, jnp.float32)
    t = time.perf_counter()
    data = arap_precompute(V32, F, b)
    res = arap_solve(data, bc32, max_iters=10, tol=0.0)
    jax.block_until_ready(res)
    t_first = time.perf_counter() - t
    t_pre = median_time(lambda: jax.block_until_ready(arap_precompute(V32, F, b)), args.repeats)
    t_solve = median_time(lambda: jax.block_until_ready(arap_solve(data, bc32, max_iters=10, tol=0.0)), args.repeats)

    e_igl = float(arap_energy(jnp.asarray(V, jnp.float32), jnp.asarray(U_igl, jnp.float32), jnp.asarray(F)))
    e_ours = float(res.energy)
    diff = float(np.abs(np.asarray(res.vertices) - U_igl).max())

    rows = [("precompute", t_igl_pre, t_pre), ("10 iterations", t_igl_solve, t_solve),
            ("total", t_igl_pre + t_igl_solve, t_pre + t_solve)]
    print(f"ARAP, icosphere(5): {len(V)} vertices, {len(F)} faces, {len(b)} handles, 10 iterations")
    print(f"{'stage':<16}{'libigl ms':>12}{'sculptjax ms':>15}{'speed-up':>11}")
    for name, a, o in rows:
        print(f"{name:<16}{1e3 * a:>12.1f}{1e3 * o:>15.1f}{a / o:>10.2f}x")
    print(f"energy: libigl {e_igl:.6f}  sculptjax {e_ours:.6f}  (ratio {e_ours / e_igl:.6f})")
    print(f"max |x_ours - x_igl| = {diff:.2e};  first call incl. compilation {1e3 * t_first:.0f} ms;"
          f"  medians of {args.repeats}")


if __name__ == "__main__":
    main()
