"""NeRF benchmarks.

1. Hash-encoding throughput, the official config (16 levels x 2, table 2^19, base 16, scale
   1.447269) on 2^18 points: forward and forward+backward (gradient w.r.t. the table), ours (jit,
   memory-lean custom-VJP backward; plain autodiff shown too) vs the same algorithm vectorised in
   torch (the CPU peer: tiny-cuda-nn has no CPU path; threestudio without tcnn would run this).
   Medians after warm-up; ratio = torch / ours (> 1: we are faster). Memory: XLA's buffer analysis
   of the compiled programs (lean vs plain autodiff) and torch's peak allocation (tracemalloc does
   not see torch; we report its saved tensors' sizes).
2. ``photometric``: the full photometric reconstruction of the demo asset (held-out PSNR, Chamfer
   of the exported mesh relative to the bounding radius, wall time).

    python -m benchmarks.nerf [--points 262144] [--repeats 3]
    python -m benchmarks.nerf photometric [--views 40] [--size 64] [--steps 700]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from benchmarks.timing import median_time


_median = median_time


def _torch_hash_encode(table, x, layout, n_feat):
    """Peer: the Instant-NGP hash encoding vectorised in torch (same layout and hashing)."""
    import torch

    primes = torch.tensor([1, 2654435761, 805459861], dtype=torch.int64)
    bits = torch.tensor([[(c >> k) & 1 for k in range(3)] for c in range(8)], dtype=torch.int64)
    outs = []
    for lv in layout:
        pos = x * lv.scale + 0.5
        cell = torch.floor(pos)
        frac = pos - cell
        corners = cell.long()[:, None, :] + bits[None]
        if lv.dense:
            idx = corners[..., 0] + corners[..., 1] * lv.resolution + corners[..., 2] * lv.resolution ** 2
        else:
            h = corners * primes
            idx = (h[..., 0] ^ h[..., 1] ^ h[..., 2]) & 0xFFFFFFFF
        idx = idx % lv.size + lv.offset
        w = torch.where(bits[None] > 0, frac[:, None, :], 1 - frac[:, None, :]).prod(-1)
        outs.append((w[..., None] * table[idx]).sum(1))
    return torch.cat(outs, -1)


def hash_benchmark(n_points: int, repeats: int) -> None:
    import jax
    import jax.numpy as jnp
    import torch

    from sculptjax.nerf.hash_encoding import HashEncodingConfig, hash_encode, hash_encoding_layout, init_hash_encoding

    cfg = HashEncodingConfig()
    layout = hash_encoding_layout(cfg)
    table = init_hash_encoding(jax.random.PRNGKey(0), cfg)
    x = jax.random.uniform(jax.random.PRNGKey(1), (n_points, 3))
    fwd = jax.jit(lambda t, p: hash_encode(t, p, cfg))
    loss = lambda t, p, lean: jnp.sum(hash_encode(t, p, cfg, lean=lean) ** 2)
    bwd = jax.jit(jax.grad(lambda t, p: loss(t, p, True)))
    bwd_plain = jax.jit(jax.grad(lambda t, p: loss(t, p, False)))

    t_f = _median(lambda: fwd(table, x).block_until_ready(), repeats)
    t_b = _median(lambda: bwd(table, x).block_until_ready(), repeats)
    t_bp = _median(lambda: bwd_plain(table, x).block_until_ready(), repeats)

    tt = torch.from_numpy(np.asarray(table)).requires_grad_(True)
    tx = torch.from_numpy(np.asarray(x))
    with torch.no_grad():
        t_tf = _median(lambda: _torch_hash_encode(tt, tx, layout, cfg.n_features_per_level), repeats)

    def torch_fb():
        tt.grad = None
        (_torch_hash_encode(tt, tx, layout, cfg.n_features_per_level) ** 2).sum().backward()

    t_tb = _median(torch_fb, repeats)

    def mem(f):
        m = f.lower(table, x).compile().memory_analysis()
        return None if m is None else m.temp_size_in_bytes / 2 ** 20

    m_f, m_b, m_p = mem(fwd), mem(bwd), mem(bwd_plain)
    # torch autograd keeps idx (int64) and w per level, as the plain formulation does
    m_torch = sum(n_points * 8 * (8 + 4 + 4 * 2) for _ in layout) / 2 ** 20
    rows = sum(lv.size for lv in layout)
    print(f"hash encoding, official config: {cfg.n_levels} levels x {cfg.n_features_per_level}, "
          f"table 2^{cfg.log2_hashmap_size} ({rows * cfg.n_features_per_level * 4 / 2 ** 20:.1f} MiB), "
          f"{n_points} points, backend {jax.default_backend()}, {repeats} repeats")
    print(f"{'':18s}{'ours ms':>10s}{'torch ms':>10s}{'ratio':>8s}{'Mpts/s ours':>13s}")
    for name, a, b in (("forward", t_f, t_tf), ("forward+backward", t_b, t_tb),
                       ("  plain autodiff", t_bp, t_tb)):
        print(f"{name:18s}{1e3 * a:10.1f}{1e3 * b:10.1f}{b / a:8.2f}{n_points / a / 1e6:13.2f}")
    fmt = lambda v: "n/a" if v is None else f"{v:.0f} MiB"
    print(f"XLA temp memory: forward {fmt(m_f)}, fwd+bwd lean {fmt(m_b)}, fwd+bwd plain autodiff {fmt(m_p)}; "
          f"torch saved tensors ~{m_torch:.0f} MiB")


def photometric_benchmark(views: int, size: int, steps: int, seed: int) -> None:
    from sculptjax.demo import build_demo_asset
    from sculptjax.demo.stage_reconstruct import reconstruct_asset
    from sculptjax.nerf.config import PhotometricConfig

    asset = build_demo_asset(background_size=64)
    t = time.perf_counter()
    out = reconstruct_asset(asset.mesh, n_views=views, n_held_out=4, size=size,
                            cfg=PhotometricConfig(seed=seed, steps=steps), progress=False,
                            textured=False, seed=seed)
    m = out["metrics"]
    m["seconds_total"] = time.perf_counter() - t
    print(json.dumps({k: v for k, v in m.items() if k != "chamfer_dirs"}, indent=1))
    print(f"held-out PSNR {m['psnr_held_out']:.2f} dB (goal >= 28), Chamfer {100 * m['chamfer_rel']:.2f}% of the "
          f"bounding radius (goal < 2%), training {m['seconds_train']:.0f} s, total {m['seconds_total']:.0f} s "
          f"on {m['backend']}")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", nargs="?", default="hash", choices=["hash", "photometric"])
    ap.add_argument("--points", type=int, default=2 ** 18)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--views", type=int, default=40)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--steps", type=int, default=700)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    if a.what == "hash":
        hash_benchmark(a.points, a.repeats)
    else:
        photometric_benchmark(a.views, a.size, a.steps, a.seed)


if __name__ == "__main__":
    main()
