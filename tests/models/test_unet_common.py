"""Shared helpers for the UNet / ControlNet / injection / LoRA tests (no tests of its own).

Builds tiny randomly-initialised diffusers models, perturbs every parameter (so zero-initialised
and identity norms are exercised by the key mapping too), saves them with ``save_pretrained`` and
compares NHWC outputs of ours with the torch reference.
"""

import numpy as np
import torch

SD1_TINY = dict(
    sample_size=8, in_channels=4, out_channels=4, block_out_channels=(32, 64), layers_per_block=2,
    down_block_types=("CrossAttnDownBlock2D", "DownBlock2D"), up_block_types=("UpBlock2D", "CrossAttnUpBlock2D"),
    cross_attention_dim=32, attention_head_dim=4, norm_num_groups=8,
)
SDXL_TINY = dict(
    sample_size=8, in_channels=4, out_channels=4, block_out_channels=(32, 64, 96), layers_per_block=2,
    down_block_types=("DownBlock2D", "CrossAttnDownBlock2D", "CrossAttnDownBlock2D"),
    up_block_types=("CrossAttnUpBlock2D", "CrossAttnUpBlock2D", "UpBlock2D"),
    transformer_layers_per_block=(1, 2, 3), attention_head_dim=(2, 4, 6), use_linear_projection=True,
    addition_embed_type="text_time", addition_time_embed_dim=8, projection_class_embeddings_input_dim=32 + 6 * 8,
    cross_attention_dim=48, norm_num_groups=16,
)

# a smaller SDXL-like config for the tests that compile many variants (injection, LoRA)
SDXL_SMALL = dict(SDXL_TINY, layers_per_block=1, transformer_layers_per_block=(1, 1, 2))


def perturb_(model: torch.nn.Module, seed: int = 0, std: float = 0.05) -> torch.nn.Module:
    """Add noise to every parameter in place (deterministic)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn(p.shape, generator=g) * std)
    return model.eval()


def rel_err(ours, ref) -> float:
    """max |ours - ref| / max |ref|."""
    ours, ref = np.asarray(ours, np.float64), np.asarray(ref, np.float64)
    return float(np.max(np.abs(ours - ref)) / max(np.max(np.abs(ref)), 1e-30))


def nchw(x):
    return torch.from_numpy(np.ascontiguousarray(np.transpose(np.asarray(x), (0, 3, 1, 2))))


def nhwc(t):
    return np.transpose(t.detach().numpy(), (0, 2, 3, 1))


def sdxl_inputs(rng, batch, h, w, cfg):
    """(sample NHWC, t (B,), ctx, added_cond) as numpy."""
    x = rng.standard_normal((batch, h, w, cfg["in_channels"])).astype(np.float32)
    t = rng.uniform(0, 999, batch).astype(np.float32)
    ctx = rng.standard_normal((batch, 7, cfg["cross_attention_dim"])).astype(np.float32)
    added = None
    if cfg.get("addition_embed_type") == "text_time":
        d_text = cfg["projection_class_embeddings_input_dim"] - 6 * cfg["addition_time_embed_dim"]
        added = {"text_embeds": rng.standard_normal((batch, d_text)).astype(np.float32),
                 "time_ids": np.tile(np.array([[64, 64, 0, 0, 64, 64]], np.float32), (batch, 1))
                 + rng.integers(0, 8, (batch, 6)).astype(np.float32)}
    return x, t, ctx, added


def torch_added(added):
    return None if added is None else {k: torch.from_numpy(v) for k, v in added.items()}
