"""Steps/s of the default guided reconstruction config (configs/reconstruct/zero123.yaml) on the
current JAX backend (meant for a GPU): a few hundred training steps of the real step function.

The prior is Zero-1-to-3 when ``--zero123 FOLDER`` names a diffusers-format folder; without
weights it is a free analytic guidance (the render pulled toward grey), so the figure is the NeRF
side of a step (field, 512-sample volume rendering with analytic normals and all regularisers,
Adam) at the official resolutions. Prints steps/s per phase of the resolution schedule.

    python -m benchmarks.nerf_gpu [--steps 300] [--zero123 FOLDER] [key=value overrides]
    python -m benchmarks.nerf_gpu --memory [chunk=4096]   # compile only: XLA's memory per phase

A step renders its rays in rematerialised chunks of ``chunk`` rays (``render_rays_chunked``), so
its memory is one chunk's graph plus per-ray outputs (~14 GiB at the default 2048 rays and 512
samples); raise ``chunk`` on a larger GPU, lower it on a smaller one (``--memory`` shows the need).
"""

from __future__ import annotations

import argparse
import time


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=300, help="timed steps (split over the phases)")
    ap.add_argument("--zero123", default=None, help="diffusers-format Zero-1-to-3 folder (optional)")
    ap.add_argument("--memory", action="store_true", help="compile each phase's step and print XLA's memory "
                    "analysis instead of timing it")
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp
    import numpy as np

    from sculptjax.config import load_config
    from sculptjax.nerf.config import ReconstructConfig
    from sculptjax.nerf.train import (init_train_state, make_guided_step, make_optimizer, phases,
                                      prepare_reference)

    cfg = load_config(ReconstructConfig, None, a.overrides).validate()
    s = 256
    yy, xx = np.mgrid[:s, :s]
    mask = (((yy - s / 2) ** 2 + (xx - s / 2) ** 2) < (s / 4) ** 2).astype(np.float32)
    image = np.stack([0.8 * mask, 0.4 * mask, 0.2 + 0 * mask], -1).astype(np.float32)
    if a.zero123:
        from sculptjax.nerf.zero123 import load_zero123_guidance

        guidance = load_zero123_guidance(a.zero123, image, mask, guidance_scale=cfg.guidance.guidance_scale,
                                         sds=cfg.guidance.sds_config())
        prior = "Zero-1-to-3"
    else:
        guidance = jax.tree_util.Partial(lambda im, v, k, st: jnp.mean((im - 0.5) ** 2))
        prior = "analytic (no weights)"
    opt = make_optimizer(cfg.optim.lr, cfg.optim.beta1, cfg.optim.beta2, cfg.optim.eps)
    fcfg = cfg.field.field_config()
    w = cfg.loss.weights().as_arrays()
    print(f"backend {jax.default_backend()} ({jax.devices()[0].device_kind}), prior {prior}, "
          f"{cfg.num_samples} samples/ray")
    ph = phases(cfg)
    per = max(a.steps // len(ph), 2)
    total_t, total_n = 0.0, 0
    for p in ph:
        step = make_guided_step(cfg, p, opt)
        ref = prepare_reference(image, mask, cfg, p.ref_resolution)
        state = init_train_state(jax.random.PRNGKey(cfg.seed), fcfg, opt)
        state = state.replace(step=jnp.asarray(p.start, jnp.int32))
        if a.memory:
            m = jax.jit(step).lower(state, ref, guidance, w).compile().memory_analysis()
            need = ("no memory analysis on this backend" if m is None else
                    f"temporaries {m.temp_size_in_bytes / 2 ** 30:.2f} GiB, "
                    f"arguments {m.argument_size_in_bytes / 2 ** 30:.2f} GiB")
            print(f"phase from step {p.start:4d}: ref {p.ref_resolution}^2, random {p.batch} x {p.rand_resolution}^2, "
                  f"chunk {cfg.chunk} rays: {need}")
            continue
        t = time.perf_counter()
        state, terms = step(state, ref, guidance, w)
        jax.block_until_ready(terms)
        compile_s = time.perf_counter() - t
        t = time.perf_counter()
        for _ in range(per):
            state, terms = step(state, ref, guidance, w)
        jax.block_until_ready(terms)
        dt = time.perf_counter() - t
        total_t += dt
        total_n += per
        print(f"phase from step {p.start:4d}: ref {p.ref_resolution}^2, random {p.batch} x {p.rand_resolution}^2: "
              f"{per / dt:7.2f} steps/s (first step incl. compile {compile_s:.1f} s), "
              f"loss {float(terms['total']):.4g}")
    if a.memory:
        return
    ends = [q.start for q in ph[1:]] + [cfg.steps]
    sched = sum(min(e, cfg.steps) - p.start for p, e in zip(ph, ends))
    rate = total_n / total_t
    print(f"overall {rate:.2f} steps/s over {total_n} timed steps (equal steps per phase); the {sched}-step "
          f"schedule would take about {sched / rate / 60:.1f} min at that mean rate")


if __name__ == "__main__":
    main()
