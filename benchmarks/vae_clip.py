"""VAE decode/encode and CLIP text encoders: sculptjax (jit, CPU) vs diffusers/transformers (torch, CPU),
side by side in one run, same random weights (torch init, copied through our converter).

Workloads (float32, no weights needed):
  * the real SDXL VAE config (83.7 M parameters): decode latents 32² and 64² (256² / 512² images),
    encode a 256² image, batch 1;
  * CLIP ViT-L/14 text encoder (SD/SDXL text_encoder, 123 M) and, unless ``--small``, OpenCLIP
    bigG/14 with projection (SDXL text_encoder_2, 695 M): batch 2 x 77 tokens, all hidden states.
Medians over ``--repeats`` runs after one warm-up (compilation excluded, reported separately).
Run: ``python -m benchmarks.vae_clip [--repeats 3] [--small] [--sizes 32 64]``.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
import torch

from sculptjax.models.clip_text import CLIPTextConfig, CLIPTextEncoder
from sculptjax.models.convert import torch_to_flax
from sculptjax.models.vae import AutoencoderKL, VAEConfig
from benchmarks.timing import median_time

SDXL_VAE = dict(in_channels=3, out_channels=3, down_block_types=["DownEncoderBlock2D"] * 4,
                up_block_types=["UpDecoderBlock2D"] * 4, block_out_channels=[128, 256, 512, 512], layers_per_block=2,
                act_fn="silu", latent_channels=4, norm_num_groups=32, sample_size=1024, scaling_factor=0.13025)
CLIP_L = dict(vocab_size=49408, hidden_size=768, intermediate_size=3072, num_hidden_layers=12, num_attention_heads=12,
              max_position_embeddings=77, hidden_act="quick_gelu", projection_dim=768)
BIG_G = dict(vocab_size=49408, hidden_size=1280, intermediate_size=5120, num_hidden_layers=32, num_attention_heads=20,
             max_position_embeddings=77, hidden_act="gelu", projection_dim=1280)


_median = median_time


def _row(name, t_ours, t_ref, compile_s):
    print(f"| {name:<34} | {t_ours * 1e3:10.1f} | {t_ref * 1e3:10.1f} | {t_ref / t_ours:6.2f}x | {compile_s:7.1f} |")


def bench_vae(repeats, sizes=(32, 64)):
    from diffusers import AutoencoderKL as TorchVAE

    torch.manual_seed(0)
    ref = TorchVAE(**SDXL_VAE).eval()
    cfg = VAEConfig.from_dict(SDXL_VAE)
    mod = AutoencoderKL(cfg)
    tmpl = jax.eval_shape(lambda: mod.init(jax.random.PRNGKey(0), jnp.zeros((1, 8, 8, 3))))["params"]
    params = torch_to_flax(ref.state_dict(), tmpl, file="torch init")
    dec = jax.jit(lambda p, z: mod.apply({"params": p}, z, method=AutoencoderKL.decode))
    enc = jax.jit(lambda p, x: mod.apply({"params": p}, x, method=AutoencoderKL.encode).mean)
    rng = np.random.default_rng(0)
    for s in sizes:
        z = rng.standard_normal((1, s, s, 4)).astype(np.float32)
        zj, zt = jnp.asarray(z), torch.from_numpy(z.transpose(0, 3, 1, 2).copy())
        t = time.perf_counter()
        dec(params, zj).block_until_ready()
        c = time.perf_counter() - t
        to = _median(lambda: dec(params, zj).block_until_ready(), repeats)
        with torch.inference_mode():
            tr = _median(lambda: ref.decode(zt).sample, repeats)
        _row(f"SDXL VAE decode {s}² -> {8 * s}²", to, tr, c)
    x = rng.uniform(-1, 1, (1, 256, 256, 3)).astype(np.float32)
    xj, xt = jnp.asarray(x), torch.from_numpy(x.transpose(0, 3, 1, 2).copy())
    t = time.perf_counter()
    enc(params, xj).block_until_ready()
    c = time.perf_counter() - t
    to = _median(lambda: enc(params, xj).block_until_ready(), repeats)
    with torch.inference_mode():
        tr = _median(lambda: ref.encode(xt).latent_dist.mean, repeats)
    _row("SDXL VAE encode 256²", to, tr, c)


def bench_clip(name, kw, proj, repeats):
    from transformers import CLIPTextConfig as HFConfig
    from transformers import CLIPTextModel, CLIPTextModelWithProjection

    torch.manual_seed(0)
    ref = (CLIPTextModelWithProjection if proj else CLIPTextModel)(HFConfig(**kw)).eval()
    cfg = CLIPTextConfig(**{k: v for k, v in kw.items()}, with_projection=proj)
    mod = CLIPTextEncoder(cfg)
    tmpl = jax.eval_shape(lambda: mod.init(jax.random.PRNGKey(0), jnp.zeros((1, 2), jnp.int32)))["params"]
    sd = {k if k.startswith(("text_model.", "text_projection.")) else "text_model." + k: v
          for k, v in ref.state_dict().items() if not k.endswith("position_ids")}
    params = torch_to_flax(sd, tmpl, file="torch init")
    ids = np.random.default_rng(0).integers(0, 49406, (2, 77)).astype(np.int64)
    ids[:, -1] = 49407
    fwd = jax.jit(lambda p, i: mod.apply({"params": p}, i))
    ij, it = jnp.asarray(ids, jnp.int32), torch.from_numpy(ids)
    t = time.perf_counter()
    jax.block_until_ready(fwd(params, ij))
    c = time.perf_counter() - t
    to = _median(lambda: jax.block_until_ready(fwd(params, ij)), repeats)
    with torch.inference_mode():
        tr = _median(lambda: ref(it, output_hidden_states=True), repeats)
    _row(f"{name} text 2x77, all hidden", to, tr, c)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--small", action="store_true", help="skip the 695 M-parameter bigG encoder")
    ap.add_argument("--sizes", type=int, nargs="+", default=[32, 64], help="VAE decode latent sizes")
    args = ap.parse_args(argv)
    print(f"jax {jax.__version__} ({jax.default_backend()}), torch {torch.__version__}, "
          f"torch threads {torch.get_num_threads()}")
    print("| workload                           |  ours (ms) | torch (ms) | speed-up | jit (s) |")
    print("|------------------------------------|------------|------------|----------|---------|")
    bench_clip("CLIP ViT-L/14", CLIP_L, False, args.repeats)
    if not args.small:
        bench_clip("OpenCLIP bigG/14 + proj", BIG_G, True, args.repeats)
    bench_vae(args.repeats, tuple(args.sizes))


if __name__ == "__main__":
    main()
