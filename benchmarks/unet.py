"""UNet forward: sculptjax (jit, Flax, NHWC) vs diffusers (torch CPU, NCHW), side by side.

  python -m benchmarks.unet                 # tiny SDXL-like config at 32^2 and 128^2, batch 2
  python -m benchmarks.unet --full 32 64    # + the real SDXL base UNet config (2.57 B params,
                                            #   fp32, random init, batch 1) at those latent sizes

Tiny configs run both sides in this process, interleaved (the machine is shared, so alternating
runs keeps the comparison fair), after warm-up; medians. The full-size config runs each side once
in its own subprocess (so each peak RSS is its own), one warm-up + ``--reps`` timed calls; the
JAX side compiles the forward from parameter shapes first (ahead of time, before any weight
exists), then builds its random parameters leaf by leaf (no ``module.init`` graph) and passes them
to the compiled forward as arguments. Peak memory is the process's peak RSS, and that peak less
the RSS once the libraries are imported (what the model, its compilation and its activations add);
"forward peak" is the peak RSS of the forward calls alone (the peak counter is reset once the
model is built, on both sides), which leaves out how the benchmark builds its random weights.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

from benchmarks.random_models import SDXL_BASE  # the real SDXL base UNet config

TINY = dict(
    block_out_channels=(32, 64, 128), layers_per_block=2,
    down_block_types=("DownBlock2D", "CrossAttnDownBlock2D", "CrossAttnDownBlock2D"),
    up_block_types=("CrossAttnUpBlock2D", "CrossAttnUpBlock2D", "UpBlock2D"),
    transformer_layers_per_block=(1, 2, 2), attention_head_dim=(1, 2, 4), use_linear_projection=True,
    addition_embed_type="text_time", addition_time_embed_dim=32, projection_class_embeddings_input_dim=256 + 6 * 32,
    cross_attention_dim=256, norm_num_groups=32,
)


def _inputs(cfg, batch, size, seq=77, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((batch, size, size, cfg.get("in_channels", 4))).astype(np.float32)
    t = np.full((batch,), 500.0, np.float32)
    ctx = rng.standard_normal((batch, seq, cfg["cross_attention_dim"])).astype(np.float32)
    d_text = cfg["projection_class_embeddings_input_dim"] - 6 * cfg["addition_time_embed_dim"]
    added = {"text_embeds": rng.standard_normal((batch, d_text)).astype(np.float32),
             "time_ids": np.tile(np.array([[1024, 1024, 0, 0, 1024, 1024]], np.float32), (batch, 1))}
    return x, t, ctx, added


def _torch_fn(model, x, t, ctx, added):
    import torch

    xs = torch.from_numpy(np.ascontiguousarray(x.transpose(0, 3, 1, 2)))
    ts, cs = torch.from_numpy(t), torch.from_numpy(ctx)
    ad = {k: torch.from_numpy(v) for k, v in added.items()}

    def run():
        with torch.inference_mode():
            return model(xs, ts, cs, added_cond_kwargs=ad).sample
    return run


def _jax_fn(module, params, x, t, ctx, added):
    import jax

    f = jax.jit(lambda p, x, t, c, a: module.apply({"params": p}, x, t, c, added_cond=a))
    args = [jax.device_put(a) for a in (x, t, ctx)] + [jax.device_put(added)]

    def run():
        return f(params, *args).block_until_ready()
    return run


def _time(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def tiny(reps: int):
    import torch
    from diffusers import UNet2DConditionModel

    from sculptjax.models.convert import torch_to_flax
    from sculptjax.models.load_unet import unet_from_config

    torch.manual_seed(0)
    tm = UNet2DConditionModel(**TINY).eval()
    n_params = sum(p.numel() for p in tm.parameters())
    module = unet_from_config(TINY)
    import jax

    x0, t0, c0, a0 = module.example_inputs((1, 8, 8))
    template = jax.eval_shape(lambda: module.init(jax.random.PRNGKey(0), x0, t0, c0, added_cond=a0))["params"]
    params = torch_to_flax(tm.state_dict(), template)
    rows = []
    for size in (32, 128):
        x, t, ctx, added = _inputs(TINY, 2, size)
        tf, jf = _torch_fn(tm, x, t, ctx, added), _jax_fn(module, params, x, t, ctx, added)
        t_compile = _time(jf)
        ours_out = np.asarray(jf())
        ref_out = tf().numpy().transpose(0, 2, 3, 1)
        err = float(np.max(np.abs(ours_out - ref_out)) / np.max(np.abs(ref_out)))
        tf()
        tt, tj = [], []
        for _ in range(reps):  # an untimed call first: see timing.interleaved_median_times
            tf()
            tt.append(_time(tf))
            jf()
            tj.append(_time(jf))
        rows.append(dict(config=f"tiny SDXL-like {n_params / 1e6:.1f}M", size=f"{size}^2 b2",
                         torch_s=float(np.median(tt)), ours_s=float(np.median(tj)), compile_s=t_compile, rel_err=err))
    return rows


def _child(side: str, size: int, reps: int):
    """One side of the full-size benchmark; prints one JSON line."""
    x, t, ctx, added = _inputs(SDXL_BASE, 1, size)
    if side == "torch":
        import torch
        from diffusers import UNet2DConditionModel
    else:
        import jax
        import jax.numpy as jnp

        from sculptjax.models.convert import flatten_params, unflatten_params
        from sculptjax.models.load_unet import unet_from_config
        jnp.zeros(1).block_until_ready()  # the runtime is up: part of the baseline
    baseline = _rss_gib("VmRSS")  # libraries, before any model
    t_build = time.perf_counter()
    if side == "torch":
        torch.manual_seed(0)
        with torch.device("cpu"):
            tm = UNet2DConditionModel(**SDXL_BASE).eval()
        n_params = sum(p.numel() for p in tm.parameters())
        fn = _torch_fn(tm, x, t, ctx, added)
    else:
        module = unet_from_config(SDXL_BASE)
        x0, t0, c0, a0 = module.example_inputs((1, 8, 8))
        template = jax.eval_shape(lambda: module.init(jax.random.PRNGKey(0), x0, t0, c0, added_cond=a0))["params"]
        # compile from shapes before any parameter exists: the compiler's working memory is spent
        # and handed back (malloc_trim) before the 10 GiB of weights are allocated
        t_compile = time.perf_counter()
        fwd = jax.jit(lambda p, x, t, c, a: module.apply({"params": p}, x, t, c, added_cond=a))
        compiled = fwd.lower(template, x, t, ctx, added).compile()
        t_compile = time.perf_counter() - t_compile
        _trim_heap()
        rss_compiled = _rss_gib("VmHWM")
        # random values from one shared pool (speed does not depend on the values; drawing 2.57 B
        # normals one by one takes minutes on this machine)
        # Each leaf is filled in place from the pool (no index arrays: an int64 index per value
        # made the construction, not the forward, set this side's peak RSS, 0.35 GiB above the
        # steady state).
        pool = np.random.default_rng(0).standard_normal(1 << 24, dtype=np.float32)
        flat, off, built = {}, 0, 0
        for path, leaf in flatten_params(template).items():
            n = int(np.prod(leaf.shape))
            if path[-1] == "scale":
                arr = np.ones(leaf.shape, np.float32)
            else:
                fan_in = int(np.prod(leaf.shape[:-1])) if len(leaf.shape) > 1 else leaf.shape[0]
                arr = np.empty(n, np.float32)
                done = 0
                while done < n:
                    k = min(n - done, pool.size - off)
                    np.multiply(pool[off:off + k], np.float32(fan_in ** -0.5), out=arr[done:done + k])
                    done, off = done + k, (off + k) % pool.size
                off = (off + 7919) % pool.size
                arr = arr.reshape(leaf.shape)
            flat[path] = jnp.asarray(arr)
            del arr
            built += n
            if built >= 1 << 24:  # hand the freed per-leaf host buffers back every 64 MiB
                _trim_heap()
                built = 0
        del pool
        params = unflatten_params(flat)
        n_params = sum(int(np.prod(v.shape)) for v in flat.values())
        del flat
        _trim_heap()
        args = [jax.device_put(a) for a in (x, t, ctx)] + [jax.device_put(added)]

        def fn():
            return compiled(params, *args).block_until_ready()
    t_build = time.perf_counter() - t_build
    _trim_heap()
    peak_build = _rss_gib("VmHWM")
    forward_reset = _reset_peak_rss()  # from here VmHWM is the peak of the forward calls alone
    t_first = _time(fn) + (t_compile if side == "ours" else 0.0)
    ts = [_time(fn) for _ in range(reps)]
    peak_forward = _rss_gib("VmHWM")
    extra = {"peak_after_compile_gib": rss_compiled} if side == "ours" else {}
    print(json.dumps(dict(side=side, size=size, n_params=n_params, build_s=t_build, first_s=t_first,
                          median_s=float(np.median(ts)), peak_gib=max(peak_build, peak_forward),
                          peak_forward_gib=peak_forward if forward_reset else None,
                          baseline_gib=baseline, **extra)),
          flush=True)


def _reset_peak_rss() -> bool:
    """Reset this process's VmHWM to its current RSS (Linux ``clear_refs`` 5); False if refused."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _rss_gib(field: str) -> float:
    """This process's resident set (VmRSS) or its peak (VmHWM) in GiB.

    Read from /proc: ``getrusage``'s ru_maxrss survives fork + exec, so a child started by a
    parent that had run the tiny benchmark reported the parent's 1.26 GiB as its own baseline.
    """
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) / 2 ** 20  # kB -> GiB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20


def _trim_heap():
    """Give freed heap pages back to the OS (glibc keeps them otherwise, and peak RSS counts them)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def full(sizes, reps: int):
    rows = []
    for size in sizes:
        res = {}
        for side in ("torch", "ours"):
            cmd = [sys.executable, "-m", "benchmarks.unet", "--_child", side, "--size", str(size), "--reps", str(reps)]
            out = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ))
            lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
            if out.returncode != 0 or not lines:
                print(f"[{side} {size}^2 failed: rc={out.returncode}] {out.stderr[-2000:]}", file=sys.stderr)
                res[side] = None
                continue
            res[side] = json.loads(lines[-1])
            print(f"  {side:5s} {size}^2: {res[side]}", file=sys.stderr, flush=True)
        if res.get("torch") and res.get("ours"):
            rows.append(dict(config=f"SDXL base {res['ours']['n_params'] / 1e9:.3f}B fp32", size=f"{size}^2 b1",
                             torch_s=res["torch"]["median_s"], ours_s=res["ours"]["median_s"],
                             compile_s=res["ours"]["first_s"], torch_peak=res["torch"]["peak_gib"],
                             ours_peak=res["ours"]["peak_gib"],
                             torch_fwd=res["torch"]["peak_forward_gib"], ours_fwd=res["ours"]["peak_forward_gib"],
                             torch_model=res["torch"]["peak_gib"] - res["torch"]["baseline_gib"],
                             ours_model=res["ours"]["peak_gib"] - res["ours"]["baseline_gib"]))
    return rows


def _print(rows):
    print(f"{'config':28s} {'latent':10s} {'diffusers s':>12s} {'ours s':>9s} {'torch/ours':>10s} "
          f"{'our 1st call s':>14s} {'peak GiB torch/ours':>20s} {'forward peak':>13s} {'above libs torch/ours':>22s} "
          f"{'rel err':>9s}")
    for r in rows:
        peak = f"{r['torch_peak']:.2f}/{r['ours_peak']:.2f}" if "torch_peak" in r else "-"
        fwd = f"{r['torch_fwd']:.2f}/{r['ours_fwd']:.2f}" if r.get("torch_fwd") and r.get("ours_fwd") else "-"
        model = f"{r['torch_model']:.2f}/{r['ours_model']:.2f}" if "torch_model" in r else "-"
        err = f"{r['rel_err']:.1e}" if "rel_err" in r else "-"
        print(f"{r['config']:28s} {r['size']:10s} {r['torch_s']:12.4f} {r['ours_s']:9.4f} "
              f"{r['torch_s'] / r['ours_s']:10.2f} {r['compile_s']:14.2f} {peak:>20s} {fwd:>13s} {model:>22s} {err:>9s}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--full", type=int, nargs="*", default=None, help="latent sizes for the real SDXL config")
    ap.add_argument("--reps", type=int, default=None)
    ap.add_argument("--no-tiny", action="store_true")
    ap.add_argument("--_child", choices=("torch", "ours"), help=argparse.SUPPRESS)
    ap.add_argument("--size", type=int, default=32, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a._child:
        _child(a._child, a.size, a.reps or 2)
        return 0
    rows = [] if a.no_tiny else tiny(a.reps or 7)
    if a.full:
        rows += full(a.full, a.reps or 2)
    _print(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
