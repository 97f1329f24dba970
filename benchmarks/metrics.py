"""Metric networks: sculptjax (Flax, jit, CPU) vs transformers (torch, CPU), images per second,
side by side in one run with the same random weights (save_pretrained -> our loader).

Workloads (float32, batch ``--batch``, no weights needed): the tiny test configs (ViT, CLIP
vision, DPT plain, DPT-Hybrid) and a ViT-S/16-sized random config (DINO ViT-S/16) at 224²; with
``--full`` also CLIP ViT-B/32 at 224² and DPT-Hybrid (MiDaS) at 384². Medians over ``--repeats``
interleaved runs after one warm-up (compilation reported separately). Run: ``python -m benchmarks.metrics``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np

from benchmarks.timing import interleaved_median_times
from tests.metrics.helpers import TINY_BIT, TINY_VIT

DINO_S16 = dict(hidden_size=384, num_hidden_layers=12, num_attention_heads=6, intermediate_size=1536,
                image_size=224, patch_size=16)
CLIP_B32 = dict(hidden_size=768, num_hidden_layers=12, num_attention_heads=12, intermediate_size=3072,
                image_size=224, patch_size=32, projection_dim=512, hidden_act="quick_gelu")
DPT_HYBRID = dict(hidden_size=768, num_hidden_layers=12, num_attention_heads=12, intermediate_size=3072, image_size=384,
                  patch_size=16, is_hybrid=True, backbone_out_indices=[2, 5, 8, 11],
                  neck_hidden_sizes=[256, 512, 768, 768], fusion_hidden_size=256, reassemble_factors=[1, 1, 1, 0.5],
                  backbone_featmap_shape=[1, 1024, 24, 24],
                  backbone_config=dict(layer_type="bottleneck", depths=[3, 4, 9], hidden_sizes=[256, 512, 1024],
                                       global_padding="same", embedding_dynamic_padding=True,
                                       out_features=["stage1", "stage2", "stage3"]))


def _workloads(full: bool):
    from transformers import (CLIPVisionConfig, CLIPVisionModelWithProjection, DPTConfig, DPTForDepthEstimation,
                              ViTConfig, ViTModel)

    from sculptjax.models import load_clip_vision, load_dino, load_midas

    tiny_dpt = dict(TINY_VIT, num_hidden_layers=4, backbone_out_indices=[0, 1, 2, 3], neck_hidden_sizes=[8, 16, 24, 32],
                    fusion_hidden_size=16)
    tiny_hyb = dict(tiny_dpt, image_size=64, patch_size=16, is_hybrid=True, backbone_config=dict(TINY_BIT),
                    backbone_featmap_shape=[1, 64, 4, 4], neck_hidden_sizes=[16, 32, 24, 32],
                    reassemble_factors=[1, 1, 1, 0.5])
    vit = (lambda kw: ViTModel(ViTConfig(**kw), add_pooling_layer=False), load_dino,
           lambda m, x: m(x).last_hidden_state[:, 0], lambda mod, p, x: mod.apply({"params": p}, x)[:, 0])
    clip = (lambda kw: CLIPVisionModelWithProjection(CLIPVisionConfig(**kw)), load_clip_vision,
            lambda m, x: m(x).image_embeds, lambda mod, p, x: mod.apply({"params": p}, x)[0])
    dpt = (lambda kw: DPTForDepthEstimation(DPTConfig(**kw)), load_midas,
           lambda m, x: m(x).predicted_depth, lambda mod, p, x: mod.apply({"params": p}, x))
    out = [("tiny ViT (DINO) 32²", vit, TINY_VIT), ("tiny CLIP vision 32²", clip, dict(TINY_VIT, projection_dim=16)),
           ("tiny DPT 32²", dpt, tiny_dpt), ("tiny DPT-Hybrid 64²", dpt, tiny_hyb),
           ("ViT-S/16 (DINO) 224²", vit, DINO_S16)]
    if full:
        out += [("CLIP ViT-B/32 224²", clip, CLIP_B32), ("DPT-Hybrid (MiDaS) 384²", dpt, DPT_HYBRID)]
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--full", action="store_true", help="also CLIP ViT-B/32 and DPT-Hybrid at full size")
    ap.add_argument("--torch-threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    ap.add_argument("--single-core", action="store_true",
                    help="pin the whole process to one core (both sides on one thread): the per-core comparison; "
                         "must be given before jax is imported")
    args = ap.parse_args(argv)
    if args.single_core:
        if "jax" in sys.modules:
            raise SystemExit("--single-core must be set before jax is imported (run as python -m benchmarks.metrics)")
        # pinning is what holds XLA:CPU to one core: its multi_thread_eigen flag alone leaves the
        # matrix products on both (measured: CPU time 1.85x the wall time with the flag off)
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
        args.torch_threads = 1
    global jax, jnp, torch
    import jax
    import jax.numpy as jnp
    import torch

    from tests.metrics.helpers import randomize

    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    print(f"jax {jax.__version__} ({jax.default_backend()}), torch {torch.__version__}, "
          f"torch threads {torch.get_num_threads()}, single core {args.single_core}, batch {args.batch}")
    print("| workload                  | ours (img/s) | torch (img/s) | ours/torch | jit (s) |")
    print("|---------------------------|--------------|---------------|------------|---------|")
    rng = np.random.default_rng(0)
    for name, (build, load, ref_fwd, our_fwd), kw in _workloads(args.full):
        ref = randomize(build(kw), 0)
        with tempfile.TemporaryDirectory() as d:
            ref.save_pretrained(d)
            module, params = load(d)
        s = kw["image_size"]
        x = rng.standard_normal((args.batch, s, s, 3)).astype(np.float32)
        xj, xt = jnp.asarray(x), torch.from_numpy(x.transpose(0, 3, 1, 2).copy())
        fwd = jax.jit(lambda p, a, m=module, f=our_fwd: f(m, p, a))
        t = time.perf_counter()
        jax.block_until_ready(fwd(params, xj))
        c = time.perf_counter() - t
        with torch.inference_mode():
            to, tr = interleaved_median_times([lambda: jax.block_until_ready(fwd(params, xj)),
                                               lambda: ref_fwd(ref, xt)], args.repeats)
        print(f"| {name:<25} | {args.batch / to:12.1f} | {args.batch / tr:13.1f} | {tr / to:9.2f}x | {c:7.1f} |")


if __name__ == "__main__":
    main()
