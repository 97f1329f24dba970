"""bf16 against fp32 on this machine: the SDXL UNet forward's time and memory, and the memory plan.

Rows (real configs, random initialisation — no weights needed):
  unet fp32 / bf16   the SDXL base UNet forward (B = 3, the sampler's [source, uncond, cond]) at
                     ``--latent``² latents: median seconds after a warm-up, side by side in one
                     process, interleaved; XLA's memory analysis of the compiled forward
                     (arguments, temporaries). XLA:CPU has no fast bf16 matrix kernels, so bf16 may
                     run slower here than fp32: the ratio is printed as measured.
  plan               ``sculptjax plan`` at ``--size`` for each precision (``--plan``; minutes per
                     precision on a CPU: every stage's program is compiled at its real size)

    python -m benchmarks.precision                        # UNet at 32² latents, fp32 vs bf16
    python -m benchmarks.precision --latent 128 --plan    # the paper's 1024² and the full plan table
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time


def unet_rows(latent: int, reps: int, smoke: bool = False):
    """{precision: dict(s, temp_gib, args_gib)} of the UNet forward, timed interleaved."""
    import jax

    from benchmarks.random_models import SDXL_BASE, TINY, random_unet
    from sculptjax.precision import Precision

    cfg = TINY if smoke else SDXL_BASE
    fns, inputs, out = {}, {}, {}
    for name in ("fp32", "bf16"):
        prec = Precision(name)
        module, params = random_unet(cfg, prec.param_dtype)
        x, t, c, a = module.example_inputs((3, latent, latent), seq_len=77)
        f = jax.jit(lambda p, x, t, c, a, module=module: module.apply({"params": p}, x, t, c, added_cond=a))
        args = (params, x, t + 500.0, c, a)
        m = f.lower(*args).compile().memory_analysis()
        f(*args).block_until_ready()  # warm-up (compiles)
        fns[name], inputs[name] = f, args
        out[name] = dict(temp_gib=m.temp_size_in_bytes / 2 ** 30, args_gib=m.argument_size_in_bytes / 2 ** 30, ts=[])
    for _ in range(reps):
        for name in ("fp32", "bf16"):
            t0 = time.perf_counter()
            fns[name](*inputs[name]).block_until_ready()
            out[name]["ts"].append(time.perf_counter() - t0)
    for r in out.values():
        r["s"] = statistics.median(r.pop("ts"))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--latent", type=int, default=32, help="latent side of the UNet forward (128 = 1024²)")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--plan", action="store_true", help="also plan the whole flow in fp32 and bf16")
    ap.add_argument("--size", type=int, default=1024, help="the plan's enhancement size")
    ap.add_argument("--smoke", action="store_true", help="a tiny UNet (a test runs it)")
    a = ap.parse_args(argv)
    import jax

    import sculptjax  # noqa: F401  (XLA:CPU flags before the backend starts)

    rows = unet_rows(a.latent, a.reps, a.smoke)
    print(f"backend {jax.default_backend()} ({jax.devices()[0].device_kind}); "
          f"{'tiny' if a.smoke else 'SDXL base'} UNet, B=3, {a.latent}² latents, median of {a.reps}")
    print("| precision | median s | bf16 / fp32 time | arguments GiB | temporaries GiB |")
    print("|---|---|---|---|---|")
    for name, r in rows.items():
        ratio = r["s"] / rows["fp32"]["s"]
        print(f"| {name} | {r['s']:.3f} | {ratio:.2f} | {r['args_gib']:.2f} | {r['temp_gib']:.2f} |")
    if a.plan:
        from sculptjax.pipeline.memory_plan import GIB
        from sculptjax.pipeline.plan_stages import plan_flow

        plans = {p: plan_flow(None, p, a.size, progress=lambda line: print(line, file=sys.stderr, flush=True))
                 for p in ("bf16", "fp32")}
        print(f"\nmemory plan at {a.size}² (peak GiB, compiled for {jax.default_backend()})")
        print("| stage | bf16 | fp32 |")
        print("|---|---|---|")
        for b, f in zip(plans["bf16"], plans["fp32"]):
            print(f"| {b.stage} | {b.peak_bytes / GIB:.2f} | {f.peak_bytes / GIB:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
