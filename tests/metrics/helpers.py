"""Tiny randomly initialised reference models (transformers, CPU torch) saved as HF folders.

Weights are re-drawn at unit scale (``randomize``) so outputs are O(1): transformers' own init
(std 0.02, zero CLS/position tokens) would make the parity checks nearly vacuous.
"""

from __future__ import annotations

import math

import numpy as np
import torch

TINY_VIT = dict(hidden_size=32, num_hidden_layers=2, num_attention_heads=4, intermediate_size=37,
                image_size=32, patch_size=8)
TINY_BIT = dict(layer_type="bottleneck", depths=[1, 1, 2], hidden_sizes=[16, 32, 64], embedding_size=8,
                num_groups=4, global_padding="same", embedding_dynamic_padding=True,
                out_features=["stage1", "stage2", "stage3"])


def randomize(model: torch.nn.Module, seed: int = 0) -> torch.nn.Module:
    """Redraw every parameter: matrices ~ N(0, 1/fan_in), vectors ~ 1 + 0.1 N (norm scales) or 0.1 N."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if p.ndim >= 2 and "token" not in name and "position" not in name and "class_embedding" not in name:
                fan_in = p.shape[1] * math.prod(p.shape[2:]) if p.ndim > 2 else p.shape[1]
                p.copy_(torch.randn(p.shape, generator=g) / math.sqrt(fan_in))
            elif name.endswith("weight") and p.ndim == 1:
                p.copy_(1.0 + 0.1 * torch.randn(p.shape, generator=g))
            else:
                p.copy_(0.5 * torch.randn(p.shape, generator=g))
    return model.eval()


def vit_folder(path, seed=0, **kw):
    """Save a tiny transformers ViTModel to ``path``; returns the torch model."""
    from transformers import ViTConfig, ViTModel

    m = randomize(ViTModel(ViTConfig(**{**TINY_VIT, **kw})), seed)
    m.save_pretrained(path)
    return m


def clip_folder(path, seed=0, full=False, **kw):
    """Save a tiny CLIPVisionModelWithProjection (or a full CLIPModel with ``full``) to ``path``."""
    from transformers import CLIPConfig, CLIPModel, CLIPVisionConfig, CLIPVisionModelWithProjection

    vcfg = CLIPVisionConfig(**{**TINY_VIT, "projection_dim": 16, **kw})
    if full:
        text = dict(hidden_size=16, num_hidden_layers=1, num_attention_heads=2, intermediate_size=20,
                    vocab_size=64, bos_token_id=0, eos_token_id=1, pad_token_id=1)
        m = CLIPModel(CLIPConfig(vision_config=vcfg.to_dict(), text_config=text, projection_dim=16))
    else:
        m = CLIPVisionModelWithProjection(vcfg)
    m = randomize(m, seed)
    m.save_pretrained(path)
    return m


def dpt_folder(path, seed=0, hybrid=False, **kw):
    """Save a tiny DPTForDepthEstimation (plain ViT, or hybrid with a BiT backbone) to ``path``."""
    from transformers import DPTConfig, DPTForDepthEstimation

    if hybrid:
        base = dict(TINY_VIT, num_hidden_layers=4, image_size=64, patch_size=16, is_hybrid=True,
                    backbone_config=dict(TINY_BIT),
                    backbone_featmap_shape=[1, 64, 4, 4], backbone_out_indices=[0, 1, 2, 3],
                    neck_hidden_sizes=[16, 32, 24, 32], fusion_hidden_size=16, reassemble_factors=[1, 1, 1, 0.5])
    else:
        base = dict(TINY_VIT, num_hidden_layers=4, backbone_out_indices=[0, 1, 2, 3],
                    neck_hidden_sizes=[8, 16, 24, 32], fusion_hidden_size=16)
    if "backbone_config" in kw:
        base["backbone_config"] = {**base.get("backbone_config", {}), **kw.pop("backbone_config")}
    m = randomize(DPTForDepthEstimation(DPTConfig(**{**base, **kw})), seed)
    m.save_pretrained(path)
    return m


def rel_err(a, b) -> float:
    """max |a - b| / max |b|."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-30))
