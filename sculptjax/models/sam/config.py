"""The fields of transformers' ``SamConfig`` (vision, prompt encoder, mask decoder) SAM's forward needs.

Defaults are those of transformers' ``SamConfig()`` for the vision part of ViT-B
(``facebook/sam-vit-base``: hidden 768, 12 layers, global attention at 2, 5, 8, 11, windows of 14).
"""

from __future__ import annotations

import dataclasses
from typing import Tuple

from sculptjax.errors import ConfigError

__all__ = ["SamVisionConfig", "SamPromptEncoderConfig", "SamMaskDecoderConfig", "SamConfig"]


def _square(d: dict, key: str, where: str) -> None:
    v = d.get(key)
    if isinstance(v, (list, tuple)):
        if len(v) != 2 or v[0] != v[1]:
            raise ConfigError(f"{where} {key}={v}: only a square {key} is supported")
        d[key] = int(v[0])


def _fields(cls, d: dict, where: str) -> dict:
    d = dict(d)
    for k in ("image_size", "patch_size"):
        _square(d, k, where)
    return {f.name: d[f.name] for f in dataclasses.fields(cls) if f.name in d}


@dataclasses.dataclass(frozen=True)
class SamVisionConfig:
    """The ViT image encoder: patch embedding, windowed/global blocks with relative positions, neck."""

    hidden_size: int = 768
    output_channels: int = 256
    num_hidden_layers: int = 12
    num_attention_heads: int = 12
    num_channels: int = 3
    image_size: int = 1024
    patch_size: int = 16
    hidden_act: str = "gelu"
    layer_norm_eps: float = 1e-6
    qkv_bias: bool = True
    mlp_ratio: float = 4.0
    use_abs_pos: bool = True
    use_rel_pos: bool = True
    window_size: int = 14
    global_attn_indexes: Tuple[int, ...] = (2, 5, 8, 11)
    num_pos_feats: int = 128
    mlp_dim: int | None = None

    @property
    def grid(self) -> int:
        """Patches per side of the (padded) input image."""
        return self.image_size // self.patch_size

    @property
    def mlp_hidden(self) -> int:
        return int(self.hidden_size * self.mlp_ratio) if self.mlp_dim is None else int(self.mlp_dim)

    def window(self, layer: int) -> int:
        """The attention window of block ``layer`` (0: global attention over the whole grid)."""
        return 0 if layer in self.global_attn_indexes else self.window_size


@dataclasses.dataclass(frozen=True)
class SamPromptEncoderConfig:
    hidden_size: int = 256
    image_size: int = 1024
    patch_size: int = 16
    mask_input_channels: int = 16
    num_point_embeddings: int = 4
    hidden_act: str = "gelu"
    layer_norm_eps: float = 1e-6

    @property
    def embedding_size(self) -> int:
        """Side of the image embedding grid (64 for 1024 / 16)."""
        return self.image_size // self.patch_size


@dataclasses.dataclass(frozen=True)
class SamMaskDecoderConfig:
    hidden_size: int = 256
    hidden_act: str = "relu"
    mlp_dim: int = 2048
    num_hidden_layers: int = 2
    num_attention_heads: int = 8
    attention_downsample_rate: int = 2
    num_multimask_outputs: int = 3
    iou_head_depth: int = 3
    iou_head_hidden_dim: int = 256
    layer_norm_eps: float = 1e-6


@dataclasses.dataclass(frozen=True)
class SamConfig:
    vision: SamVisionConfig = SamVisionConfig()
    prompt: SamPromptEncoderConfig = SamPromptEncoderConfig()
    decoder: SamMaskDecoderConfig = SamMaskDecoderConfig()

    @classmethod
    def from_dict(cls, d: dict) -> "SamConfig":
        """From a ``config.json`` dict of a transformers ``SamModel`` (unknown keys ignored)."""
        v = _fields(SamVisionConfig, d.get("vision_config") or {}, "vision_config")
        if "global_attn_indexes" in v:
            v["global_attn_indexes"] = tuple(int(i) for i in v["global_attn_indexes"])
        vision = SamVisionConfig(**v)
        prompt = SamPromptEncoderConfig(**_fields(SamPromptEncoderConfig, d.get("prompt_encoder_config") or {},
                                                  "prompt_encoder_config"))
        decoder = SamMaskDecoderConfig(**_fields(SamMaskDecoderConfig, d.get("mask_decoder_config") or {},
                                                 "mask_decoder_config"))
        cfg = cls(vision, prompt, decoder)
        if 2 * vision.num_pos_feats != prompt.hidden_size or vision.output_channels != prompt.hidden_size \
                or decoder.hidden_size != prompt.hidden_size:
            raise ConfigError(f"config.json: vision output_channels ({vision.output_channels}), 2 x num_pos_feats "
                              f"({2 * vision.num_pos_feats}), prompt and decoder hidden sizes ({prompt.hidden_size}, "
                              f"{decoder.hidden_size}) must agree")
        if prompt.embedding_size != vision.grid:
            raise ConfigError(f"config.json: the prompt encoder's grid {prompt.embedding_size} differs from the "
                              f"image encoder's {vision.grid}")
        return cfg
