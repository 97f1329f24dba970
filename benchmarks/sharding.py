"""Per-device memory of the sharded enhancement grid on 1, 2, 4, ... devices.

The program is ``pipeline.make_enhance_fn`` (inversion, PnP sampling with injection, ControlNet,
blend-in) over a grid of K knob settings, the knob axis split across D devices, parameters
replicated. For each D it prints XLA's memory analysis of the compiled per-device program
(arguments, outputs, temporaries) and the wall time of one grid call. The temporaries (the K / D
settings' activations) fall with D; the arguments (one replica of the parameters) do not — a
parameter set that alone does not fit one device would need a fully-sharded layout instead.

    python -m benchmarks.sharding                 # tiny random UNet + ControlNet, K = 8, on 1, 2, 4 host devices
    python -m benchmarks.sharding --full          # real SDXL base UNet + depth ControlNet (random init),
                                                  # 1024² (128² latents), on the GPUs present

On the CPU it re-runs itself with ``XLA_FLAGS=--xla_force_host_platform_device_count=4`` (host
devices share one memory, so only the per-device figures of the analysis mean anything there).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

FORCE = "--xla_force_host_platform_device_count=4"


def grid_rows(full: bool, grid: int, latent: int, steps: int, device_counts=None, dtype: str = "float32",
              with_control: bool = True):
    """One dict per device count: devices, K, argument / output / temporary MiB per device, seconds.
    ``with_control``: with the depth ControlNet (False: the UNet alone, a smaller program)."""
    import jax
    import jax.numpy as jnp

    from benchmarks.random_models import (SDXL_BASE, SDXL_CONTROLNET, TINY, TINY_CONTROLNET, random_base,
                                          random_controlnet, random_program_inputs, random_unet)
    from sculptjax.diffusion.enhance import EnhanceConfig
    from sculptjax.pipeline import make_enhance_fn, run_enhance_fn
    from sculptjax.sharding import pad_batch, padded_size

    dt = jnp.bfloat16 if dtype == "bfloat16" else jnp.float32
    ucfg, ccfg = (SDXL_BASE, SDXL_CONTROLNET) if full else (TINY, TINY_CONTROLNET)
    unet, control = random_unet(ucfg, dt), random_controlnet(ccfg, dt) if with_control else None
    base = random_base(unet)
    cfg = EnhanceConfig(num_inference_steps=steps, use_refiner=False, mask_dilation=5,
                        use_depth_control=with_control)
    inputs = random_program_inputs(ucfg, latent) + (jax.random.PRNGKey(0),)
    n = len(jax.devices())
    counts = device_counts or [d for d in (1, 2, 4, 8, 16) if d <= n]
    knobs = {"tau_f": jnp.linspace(0.0, 1.0, grid), "tau_A": jnp.full((grid,), cfg.tau_A),
             "guidance_scale": jnp.linspace(1.0, 7.0, grid), "controlnet_scale": jnp.full((grid,), 0.5)}
    rows = []
    for d in counts:
        fn = make_enhance_fn(base, cfg, controlnet=control, devices=d)
        params = (unet.params, None if control is None else control.params, None)
        pad = pad_batch(knobs, padded_size(grid, fn.mesh))
        lowered = fn.run.lower(*params[:2], *inputs, pad)
        mem = lowered.compile().memory_analysis()
        mib = lambda b: round(float(b) / 2 ** 20, 1)  # noqa: E731
        t0 = time.perf_counter()
        jax.block_until_ready(run_enhance_fn(fn, cfg, params, inputs, knobs))
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        jax.block_until_ready(run_enhance_fn(fn, cfg, params, inputs, knobs))
        rows.append(dict(devices=d, grid=grid, args_mib=mib(mem.argument_size_in_bytes),
                         out_mib=mib(mem.output_size_in_bytes), temp_mib=mib(mem.temp_size_in_bytes),
                         first_s=round(first, 2), s=round(time.perf_counter() - t0, 3)))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--full", action="store_true", help="real SDXL base UNet + depth ControlNet (random init)")
    ap.add_argument("--grid", type=int, default=8, help="knob settings K in the grid")
    ap.add_argument("--latent", type=int, default=None, help="latent side (default 8 tiny, 128 full)")
    ap.add_argument("--steps", type=int, default=3, help="DDIM steps (inversion and sampling)")
    ap.add_argument("--dtype", default="float32", choices=("float32", "bfloat16"))
    a = ap.parse_args(argv)
    import jax

    if jax.default_backend() == "cpu" and len(jax.devices()) < 4 and FORCE not in os.environ.get("XLA_FLAGS", ""):
        env = dict(os.environ, XLA_FLAGS=(os.environ.get("XLA_FLAGS", "") + " " + FORCE).strip())
        return subprocess.call([sys.executable, "-m", "benchmarks.sharding"] + list(argv or sys.argv[1:]), env=env)
    latent = a.latent or (128 if a.full else 8)
    rows = grid_rows(a.full, a.grid, latent, a.steps, dtype=a.dtype)
    print(f"enhancement grid K={a.grid}, {latent}² latents, {a.steps} steps, {a.dtype}, "
          f"{'SDXL base + depth ControlNet' if a.full else 'tiny UNet + ControlNet'} (random init), "
          f"backend {jax.default_backend()} ({jax.devices()[0].device_kind})")
    print("| devices | args MiB/device | outputs MiB/device | temporaries MiB/device | first call s | grid call s |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['devices']} | {r['args_mib']} | {r['out_mib']} | {r['temp_mib']} | {r['first_s']} | {r['s']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
