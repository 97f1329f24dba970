"""Enhancement stage speed: one PnP step vs one plain CFG DDIM step on the same UNet, and the whole
sampler, sculptjax (JAX) side by side with a diffusers reference (torch, conv2 hooks + attn1
processors) in one run. Medians after warm-up (the step variants timed in turn, round after round);
ratios printed as a table.

Goal: a PnP step costs at most 1.6x a plain DDIM step (three streams batched in one call,
versus CFG's two). Rows:
  pnp step         [source, uncond, cond] in one UNet call, injection on (official layer sets)
  ddim step        plain CFG DDIM step, [uncond, cond]
  pnp 3 calls      source, uncond, cond as three UNet calls without injection (a bound, not an
                   alternative: injection links the calls)
  sampler          the whole N-step PnP sampler (lax.scan) vs the diffusers loop

Run: ``python -m benchmarks.enhance [--steps 100] [--latent 16] [--repeats 5]`` (tiny random SDXL-like
UNet); ``--full`` builds the full-size SDXL UNet (random init) at 128x128 latents (for a GPU).
"""

from __future__ import annotations

import argparse
import tempfile

import jax
import jax.numpy as jnp
import numpy as np
from benchmarks.timing import interleaved_median_times, median_time

TINY = dict(sample_size=16, in_channels=4, out_channels=4, block_out_channels=(32, 64), layers_per_block=2,
            down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"),
            up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"), cross_attention_dim=32, attention_head_dim=(2, 4),
            transformer_layers_per_block=(1, 2), norm_num_groups=8, addition_embed_type="text_time",
            addition_time_embed_dim=8, projection_class_embeddings_input_dim=80, use_linear_projection=True)
SDXL = dict(sample_size=128, in_channels=4, out_channels=4, block_out_channels=(320, 640, 1280), layers_per_block=2,
            down_block_types=("DownBlock2D", "CrossAttnDownBlock2D", "CrossAttnDownBlock2D"),
            up_block_types=("CrossAttnUpBlock2D", "CrossAttnUpBlock2D", "UpBlock2D"), cross_attention_dim=2048,
            attention_head_dim=(5, 10, 20), transformer_layers_per_block=(1, 2, 10), norm_num_groups=32,
            addition_embed_type="text_time", addition_time_embed_dim=256,
            projection_class_embeddings_input_dim=2816, use_linear_projection=True)
SCHED = dict(beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear", clip_sample=False,
             set_alpha_to_one=False, steps_offset=1)


_median = median_time


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--latent", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--full", action="store_true", help="full-size SDXL UNet at 128x128 latents (GPU)")
    ap.add_argument("--no-torch", action="store_true", help="skip the diffusers reference")
    ap.add_argument("--torch-threads", type=int, default=1, help="torch intra-op threads (default 1: the CPU "
                    "is shared; XLA's CPU client also runs one stream per op here)")
    args = ap.parse_args(argv)

    from sculptjax.diffusion.ddim import ddim_schedule, ddim_step
    from sculptjax.diffusion.pnp import controlled_eps_fn, pnp_sample
    from sculptjax.diffusion.schedules import ScheduleConfig
    from sculptjax.models.injection import Injection, pnp_plan
    from sculptjax.models.load_unet import load_unet, unet_from_config

    cfg = SDXL if args.full else TINY
    h = 128 if args.full else args.latent
    L, D = 77 if args.full else 5, cfg["cross_attention_dim"]
    P = cfg["projection_class_embeddings_input_dim"] - 6 * cfg["addition_time_embed_dim"]
    rng = np.random.default_rng(0)
    torch_m = None
    if args.full:
        module = unet_from_config(dict(cfg), dtype=jnp.bfloat16 if jax.default_backend() == "gpu" else jnp.float32)
        params = module.init_params(jax.random.PRNGKey(0), (1, h, h), L)
        args.no_torch = True  # a full torch SDXL on this machine's CPU is not a fair or feasible peer
    else:
        import torch
        from diffusers import UNet2DConditionModel

        torch.manual_seed(0)
        torch_m = UNet2DConditionModel(**cfg).eval()
        d = tempfile.mkdtemp()
        torch_m.save_pretrained(d)
        module, params = load_unet(d)
    sites = module.site_names()
    plan = pnp_plan(tuple(s for s in sites["resnets"] if s.startswith("up_blocks.0.")), sites["attentions"])
    sched = ddim_schedule(ScheduleConfig(**SCHED), args.steps)
    cond = {"text": jnp.asarray(rng.standard_normal((3, L, D)), jnp.float32),
            "added": {"text_embeds": jnp.asarray(rng.standard_normal((3, P)), jnp.float32),
                      "time_ids": jnp.full((3, 6), float(8 * h), jnp.float32)}}

    def unet_fn(x, t, c, *, down_residuals=None, mid_residual=None, injection=None):
        return module.apply({"params": params}, x.astype(module.dtype), t, c["text"].astype(module.dtype),
                            added_cond=c["added"], injection=injection).astype(jnp.float32)

    eps_fn = controlled_eps_fn(unet_fn, None, None, 0.0)
    z = jnp.asarray(rng.standard_normal((h, h, 4)), jnp.float32)
    src = jnp.asarray(rng.standard_normal((args.steps, h, h, 4)), jnp.float32)
    take = lambda c, idx: jax.tree_util.tree_map(lambda a: a[idx], c)  # noqa: E731

    @jax.jit
    def pnp_step(z, s, i):
        eps = eps_fn(jnp.stack([s, z, z]), sched.timesteps[i], cond, Injection(plan, jnp.bool_(True), jnp.bool_(True)))
        return ddim_step(sched, i, z, eps[1] + 5.0 * (eps[2] - eps[1])).prev_sample

    @jax.jit
    def ddim_cfg_step(z, i):
        eps = eps_fn(jnp.stack([z, z]), sched.timesteps[i], take(cond, slice(1, 3)))
        return ddim_step(sched, i, z, eps[0] + 5.0 * (eps[1] - eps[0])).prev_sample

    @jax.jit
    def pnp_three_calls(z, s, i):
        t = sched.timesteps[i]
        outs = [eps_fn(x[None], t, take(cond, slice(k, k + 1))) for k, x in enumerate((s, z, z))]
        return ddim_step(sched, i, z, outs[1][0] + 5.0 * (outs[2][0] - outs[1][0])).prev_sample

    @jax.jit
    def sampler(src):
        return pnp_sample(eps_fn, sched, src, cond, plan=plan, tau_f=0.2, tau_A=0.5, guidance_scale=5.0).latent

    i0 = jnp.int32(3)
    r = args.repeats
    # the three step variants in turn, round after round: their ratios are what the goal is about
    steps = interleaved_median_times([lambda: pnp_step(z, src[0], i0).block_until_ready(),
                                      lambda: ddim_cfg_step(z, i0).block_until_ready(),
                                      lambda: pnp_three_calls(z, src[0], i0).block_until_ready()], r)
    rows = dict(zip(("pnp step", "ddim step", "pnp 3 calls"), steps))
    rows["sampler"] = _median(lambda: sampler(src).block_until_ready(), max(1, r // 2))
    peer = {}
    if not args.no_torch:
        import torch

        from diffusers import DDIMScheduler

        ts = DDIMScheduler(**SCHED)
        ts.set_timesteps(args.steps)
        torch.set_num_threads(args.torch_threads)
        tc = {k: torch.from_numpy(np.array(v)) for k, v in
              (("text", cond["text"]), ("te", cond["added"]["text_embeds"]), ("ti", cond["added"]["time_ids"]))}
        zt = torch.from_numpy(np.asarray(z).transpose(2, 0, 1)[None].copy())
        st = torch.from_numpy(np.asarray(src).transpose(0, 3, 1, 2).copy())
        hooks = [torch_m.get_submodule(n).conv2.register_forward_hook(
            lambda m, i, o: torch.cat([o[:1]] * 3)) for n in plan.resnets]

        def t_call(x, t, sl):
            return torch_m(x, t, tc["text"][sl], added_cond_kwargs={"text_embeds": tc["te"][sl],
                                                                     "time_ids": tc["ti"][sl]}).sample

        def t_pnp():
            with torch.no_grad():
                e = t_call(torch.cat([st[0:1], zt, zt]), ts.timesteps[3], slice(0, 3))
                return ts.step(e[1:2] + 5.0 * (e[2:3] - e[1:2]), ts.timesteps[3], zt).prev_sample

        def t_sampler():
            x = zt
            with torch.no_grad():
                for k, t in enumerate(ts.timesteps):
                    e = t_call(torch.cat([st[args.steps - 1 - k:args.steps - k], x, x]), t, slice(0, 3))
                    x = ts.step(e[1:2] + 5.0 * (e[2:3] - e[1:2]), t, x).prev_sample
            return x

        peer["pnp step"] = _median(t_pnp, r)
        for hk in hooks:
            hk.remove()

        def t_ddim():
            with torch.no_grad():
                e = t_call(torch.cat([zt, zt]), ts.timesteps[3], slice(1, 3))
                return ts.step(e[0:1] + 5.0 * (e[1:2] - e[0:1]), ts.timesteps[3], zt).prev_sample

        peer["ddim step"] = _median(t_ddim, r)
        hooks = [torch_m.get_submodule(n).conv2.register_forward_hook(
            lambda m, i, o: torch.cat([o[:1]] * 3)) for n in plan.resnets]
        peer["sampler"] = _median(t_sampler, max(1, r // 2))
        for hk in hooks:
            hk.remove()
    name = "full SDXL UNet" if args.full else f"tiny SDXL-like UNet {TINY['block_out_channels']}"
    print(f"\nenhance benchmark: {name}, latents {h}x{h}, {args.steps} DDIM steps, backend {jax.default_backend()}"
          f" ({jax.devices()[0].device_kind})")
    print(f"{'row':<14}{'sculptjax ms':>14}{'diffusers ms':>14}{'diffusers/ours':>16}")
    for k, v in rows.items():
        pv = peer.get(k)
        print(f"{k:<14}{1e3 * v:>14.2f}" + (f"{1e3 * pv:>14.2f}{pv / v:>16.2f}" if pv else f"{'-':>14}{'-':>16}"))
    print(f"\nPnP step / plain DDIM step (sculptjax): {rows['pnp step'] / rows['ddim step']:.2f}x  (goal <= 1.6x)")
    print(f"PnP batched / three calls (sculptjax): {rows['pnp step'] / rows['pnp 3 calls']:.2f}x")
    if "pnp step" in peer:
        print(f"PnP step / plain DDIM step (diffusers): {peer['pnp step'] / peer['ddim step']:.2f}x")


if __name__ == "__main__":
    main()
