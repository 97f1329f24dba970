"""SAM's image encoder: sculptjax (jit, XLA:CPU) vs transformers' ``SamVisionModel`` (torch, CPU).

Workload: the ViT-B encoder of ``facebook/sam-vit-base`` at its real config (hidden 768, 12 blocks,
windows of 14 with global attention at blocks 2, 5, 8, 11, decomposed relative positions, neck to
256 channels), random weights (torch init, perturbed so that the zero-initialised position tables
matter, copied through our converter), float32, one 1024² image. Times are medians of
``--repeats`` calls, timed interleaved in this process after a warm-up each (compilation
reported separately). Peak memory: each implementation runs one forward in a fresh subprocess
(spawned, model built and ours compiled there first), and the figure is the peak resident set
during that forward (``/proc/self/statm`` sampled every 2 ms by a thread) minus the RSS just before it, so
weights and inputs are excluded; for ours XLA's own estimate of the compiled function's temporary
buffers (``memory_analysis().temp_size_in_bytes``) is printed too.
Run: ``python -m benchmarks.sam [--repeats 3] [--image-size 1024]``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np
import torch

from benchmarks.timing import interleaved_median_times
from sculptjax.models.convert import torch_to_flax
from sculptjax.models.sam import SamVisionConfig
from sculptjax.models.sam.image_encoder import SamVisionEncoder


def _build(image_size: int):
    """(torch SamVisionModel, our module, our params, jitted forward) with the same random weights."""
    from transformers import SamVisionConfig as TorchConfig, SamVisionModel

    torch.manual_seed(0)
    ref = SamVisionModel(TorchConfig(image_size=image_size)).eval()
    with torch.no_grad():
        for p in ref.parameters():
            p.add_(torch.randn_like(p) * 0.02)
    cfg = SamVisionConfig(image_size=image_size)
    mod = SamVisionEncoder(cfg)
    x = jax.ShapeDtypeStruct((1, image_size, image_size, 3), jnp.float32)
    tmpl = jax.eval_shape(mod.init, jax.random.PRNGKey(0), x)["params"]
    params = torch_to_flax(ref.state_dict(), tmpl, file="torch init",
                           key_map=lambda k: k.removeprefix("vision_encoder."))
    fwd = jax.jit(lambda p, a: mod.apply({"params": p}, a))
    return ref, params, fwd


def _rss() -> int:
    """This process's resident set in bytes (Linux: /proc/self/statm)."""
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _rss_growth(fn) -> int:
    """Peak RSS during ``fn()`` minus the RSS before it (bytes), sampled every 2 ms."""
    before = _rss()
    peak = [before]
    done = threading.Event()

    def sample():
        while not done.is_set():
            peak[0] = max(peak[0], _rss())
            time.sleep(0.002)

    th = threading.Thread(target=sample)
    th.start()
    try:
        fn()
    finally:
        done.set()
        th.join()
    return max(peak[0], _rss()) - before


def _peak_rss_child(which: str, image_size: int, q) -> None:
    ref, params, fwd = _build(image_size)
    x = np.random.default_rng(0).standard_normal((1, image_size, image_size, 3)).astype(np.float32)
    if which == "ours":
        xj = jnp.asarray(x)
        compiled = fwd.lower(params, xj).compile()
        del ref
        grow = _rss_growth(lambda: compiled(params, xj).block_until_ready())
        temp = compiled.memory_analysis().temp_size_in_bytes
    else:
        del params
        xt = torch.from_numpy(x.transpose(0, 3, 1, 2).copy())
        with torch.no_grad():
            grow = _rss_growth(lambda: ref(xt))
        temp = None
    q.put((grow, temp))


def peak_memory(which: str, image_size: int):
    """(peak RSS growth in bytes during one forward, XLA temp bytes or None), in a fresh process."""
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_peak_rss_child, args=(which, image_size, q))
    p.start()
    out = q.get()
    p.join()
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--image-size", type=int, default=1024)
    ap.add_argument("--settle", type=int, default=0,
                    help="untimed calls before each timed one (a forward takes seconds: 0 suffices)")
    ap.add_argument("--no-memory", action="store_true", help="skip the two peak-memory subprocesses")
    args = ap.parse_args(argv)
    s = args.image_size
    ref, params, fwd = _build(s)
    x = np.random.default_rng(0).standard_normal((1, s, s, 3)).astype(np.float32)
    xj, xt = jnp.asarray(x), torch.from_numpy(x.transpose(0, 3, 1, 2).copy())
    t = time.perf_counter()
    ours_out = np.asarray(fwd(params, xj))
    compile_s = time.perf_counter() - t
    with torch.no_grad():
        ref_out = ref(xt).last_hidden_state.numpy().transpose(0, 2, 3, 1)
    err = float(np.abs(ours_out - ref_out).max() / np.abs(ref_out).max())

    def ours():
        fwd(params, xj).block_until_ready()

    def theirs():
        with torch.no_grad():
            ref(xt)

    t_ours, t_ref = interleaved_median_times([ours, theirs], args.repeats, settle=args.settle)
    print(f"SAM ViT-B image encoder, {s}² float32, batch 1, {torch.get_num_threads()} torch threads, "
          f"{jax.devices()[0].platform}; max rel. error vs torch {err:.1e}; first call (compile + run) {compile_s:.1f} s")
    print("| implementation | median (s) | ratio torch / ours |")
    print("|---|---|---|")
    print(f"| sculptjax (jit) | {t_ours:.2f} | {t_ref / t_ours:.2f}x |")
    print(f"| transformers (torch) | {t_ref:.2f} | 1.00x |")
    if not args.no_memory:
        del ref, params, fwd
        m_ours, temp = peak_memory("ours", s)
        m_ref, _ = peak_memory("torch", s)
        print(f"peak RSS growth during one forward (fresh process each): sculptjax {m_ours / 2**30:.2f} GiB "
              f"(XLA temp buffers {temp / 2**30:.2f} GiB), transformers {m_ref / 2**30:.2f} GiB")


if __name__ == "__main__":
    main()
