"""``UNetConfig``: a diffusers ``UNet2DConditionModel`` / ``ControlNetModel`` ``config.json``,
validated and resolved into per-block :class:`BlockSpec` s (the rules of diffusers' ``__init__``).

Resolution rules (diffusers):
* ``num_attention_heads = num_attention_heads or attention_head_dim`` — SD/SDXL configs store the
  *head count* in ``attention_head_dim`` (diffusers issue 2011); a block's head dim is
  ``out_channels // heads``.
* Per-block ints (``layers_per_block``, ``transformer_layers_per_block``, heads, cross dims) broadcast
  to every block; the up path reverses them (``reverse_transformer_layers_per_block`` overrides).
* Up block i has ``layers_per_block[rev i] + 1`` resnets; resnet j eats the previous output (j = 0)
  or ``out`` channels, concatenated with a skip of ``in`` channels (last j) or ``out`` channels.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Dict, Optional, Tuple

from sculptjax.errors import ConfigError
from sculptjax.io.config_json import check_config_types, read_config_json
from sculptjax.models.unet_blocks import BlockSpec

__all__ = ["UNetConfig"]

_DOWN = {"CrossAttnDownBlock2D": True, "DownBlock2D": False}
_UP = {"CrossAttnUpBlock2D": True, "UpBlock2D": False}
_MID = {"UNetMidBlock2DCrossAttn": True, "UNetMidBlock2D": False, None: None}

# keys whose non-default value we do not implement: (key, default)
_UNSUPPORTED = {
    "center_input_sample": False, "class_embed_type": None, "num_class_embeds": None,
    "encoder_hid_dim": None, "encoder_hid_dim_type": None, "dual_cross_attention": False,
    "time_embedding_type": "positional", "time_cond_proj_dim": None, "attention_type": "default",
    "class_embeddings_concat": False, "cross_attention_norm": None, "time_embedding_act_fn": None,
    "timestep_post_act": None, "time_embedding_dim": None,
}


# The type of every config.json field the UNet reads (sculptjax.io.config_json kinds).
_KINDS = {
    "in_channels": "int", "out_channels": "int", "down_block_types": "strs", "up_block_types": "strs",
    "mid_block_type": "str|null", "block_out_channels": "ints", "layers_per_block": "int|ints",
    "transformer_layers_per_block": "int|intss", "reverse_transformer_layers_per_block": "intss|null",
    "attention_head_dim": "int|ints|null", "num_attention_heads": "int|ints|null",
    "cross_attention_dim": "int|ints", "only_cross_attention": "bool|bools",
    "mid_block_only_cross_attention": "bool|null", "norm_num_groups": "int|null", "norm_eps": "num",
    "act_fn": "str", "use_linear_projection": "bool|null", "resnet_time_scale_shift": "str",
    "resnet_skip_time_act": "bool|null", "resnet_out_scale_factor": "num", "downsample_padding": "int",
    "mid_block_scale_factor": "num", "flip_sin_to_cos": "bool|null", "freq_shift": "num",
    "conv_in_kernel": "int", "conv_out_kernel": "int", "addition_embed_type": "str|null",
    "addition_time_embed_dim": "int|null", "projection_class_embeddings_input_dim": "int|null",
    "conditioning_channels": "int", "conditioning_embedding_out_channels": "ints",
    "global_pool_conditions": "bool|null", "controlnet_conditioning_channel_order": "str",
}


def _per_block(v, n, key, src):
    if isinstance(v, (list, tuple)):
        if len(v) != n:
            raise ConfigError(f"{src}: {key} has {len(v)} entries for {n} blocks")
        return tuple(tuple(x) if isinstance(x, list) else x for x in v)
    return (v,) * n


@dataclasses.dataclass(frozen=True)
class UNetConfig:
    """Resolved, hashable UNet / ControlNet config (only what changes the computation)."""

    in_channels: int = 4
    out_channels: int = 4
    block_out_channels: Tuple[int, ...] = (320, 640, 1280, 1280)
    down_blocks: Tuple[BlockSpec, ...] = ()
    mid_block: Optional[BlockSpec] = None
    up_blocks: Tuple[BlockSpec, ...] = ()
    cross_attention_dim: int = 1280
    flip_sin_to_cos: bool = True
    freq_shift: float = 0.0
    act_fn: str = "silu"
    norm_num_groups: Optional[int] = 32
    norm_eps: float = 1e-5
    conv_in_kernel: int = 3
    conv_out_kernel: int = 3
    addition_embed_type: Optional[str] = None
    addition_time_embed_dim: Optional[int] = None
    projection_class_embeddings_input_dim: Optional[int] = None
    # ControlNet-only
    conditioning_channels: int = 3
    conditioning_embedding_out_channels: Tuple[int, ...] = (16, 32, 96, 256)
    global_pool_conditions: bool = False
    bgr_conditioning: bool = False
    # the file it came from, for error messages: not part of the architecture, so two checkpoints
    # of one architecture compare (and hash) equal and share traced templates and compiled programs
    source: str = dataclasses.field(default="<config>", compare=False)

    @property
    def time_embed_dim(self) -> int:
        return self.block_out_channels[0] * 4

    @classmethod
    def from_file(cls, path) -> "UNetConfig":
        path = Path(path)
        return cls.from_dict(read_config_json(path, "diffusers config"), source=str(path))

    @classmethod
    def from_dict(cls, d: Dict[str, Any], source: str = "<config>", controlnet: bool = False) -> "UNetConfig":
        if not isinstance(d, dict):
            raise ConfigError(f"{source}: a diffusers config must be a JSON object, got a {type(d).__name__}")
        check_config_types(d, _KINDS, source)
        aet, down_types, up_types, mid_type = _block_types(d, source, controlnet)
        n = len(down_types)
        boc = tuple(d.get("block_out_channels", (320, 640, 1280, 1280)))
        if len(boc) != n:
            raise ConfigError(f"{source}: {len(boc)} block_out_channels for {n} down blocks")
        heads = d.get("num_attention_heads") or d.get("attention_head_dim", 8)
        heads = _per_block(heads, n, "attention_head_dim", source)
        cross_dim = _per_block(d.get("cross_attention_dim", 1280), n, "cross_attention_dim", source)
        if len(set(cross_dim)) != 1:
            raise ConfigError(f"{source}: per-block cross_attention_dim {cross_dim} is not supported")
        lpb = _per_block(d.get("layers_per_block", 2), n, "layers_per_block", source)
        tlpb = _per_block(d.get("transformer_layers_per_block", 1), n, "transformer_layers_per_block", source)
        rev_tlpb = d.get("reverse_transformer_layers_per_block")
        oca = d.get("only_cross_attention", False)
        mid_oca = d.get("mid_block_only_cross_attention")
        if isinstance(oca, bool):
            mid_oca = oca if mid_oca is None else mid_oca
        oca = _per_block(oca, n, "only_cross_attention", source)
        mid_oca = bool(mid_oca) if mid_oca is not None else False
        groups = d.get("norm_num_groups", 32)
        common = dict(groups=groups if groups is not None else 32, eps=float(d.get("norm_eps", 1e-5)),
                      act_fn=d.get("act_fn", "silu"), use_linear_projection=bool(d.get("use_linear_projection", False)),
                      time_embedding_norm=d.get("resnet_time_scale_shift", "default"),
                      skip_time_act=bool(d.get("resnet_skip_time_act", False)))
        out_scale = float(d.get("resnet_out_scale_factor", 1.0))

        down = []
        for i, t in enumerate(down_types):
            down.append(BlockSpec(cross=_DOWN[t], num_layers=lpb[i], out_channels=boc[i],
                                  transformer_layers=_layer_counts(tlpb[i], lpb[i]), heads=heads[i],
                                  resample=i < n - 1, only_cross_attention=bool(oca[i]),
                                  output_scale_factor=out_scale,
                                  downsample_padding=int(d.get("downsample_padding", 1)), **common))
        mid = None
        if _MID[mid_type] is not None:
            mid_common = dict(common)
            if groups is None:
                mid_common["groups"] = min(boc[-1] // 4, 32)
            mid = BlockSpec(cross=_MID[mid_type], num_layers=1, out_channels=boc[-1],
                            transformer_layers=_layer_counts(tlpb[-1], 1), heads=heads[-1],
                            only_cross_attention=mid_oca,
                            output_scale_factor=float(d.get("mid_block_scale_factor", 1.0)), **mid_common)
        rtl = tuple(rev_tlpb) if rev_tlpb is not None else tlpb[::-1]
        up = _up_blocks(up_types, boc, heads, lpb, rtl, oca, out_scale, common)
        if aet == "text_time" and (d.get("addition_time_embed_dim") is None
                                   or d.get("projection_class_embeddings_input_dim") is None):
            raise ConfigError(f"{source}: addition_embed_type='text_time' needs addition_time_embed_dim and "
                              "projection_class_embeddings_input_dim")
        order = d.get("controlnet_conditioning_channel_order", "rgb")
        if order not in ("rgb", "bgr"):
            raise ConfigError(f"{source}: controlnet_conditioning_channel_order={order!r} (rgb or bgr)")
        return cls(in_channels=int(d.get("in_channels", 4)), out_channels=int(d.get("out_channels", 4)),
                   block_out_channels=boc, down_blocks=tuple(down), mid_block=mid, up_blocks=tuple(up),
                   cross_attention_dim=int(cross_dim[0]), flip_sin_to_cos=bool(d.get("flip_sin_to_cos", True)),
                   freq_shift=float(d.get("freq_shift", 0)), act_fn=common["act_fn"], norm_num_groups=groups,
                   norm_eps=common["eps"], conv_in_kernel=int(d.get("conv_in_kernel", 3)),
                   conv_out_kernel=int(d.get("conv_out_kernel", 3)), addition_embed_type=aet,
                   addition_time_embed_dim=d.get("addition_time_embed_dim"),
                   projection_class_embeddings_input_dim=d.get("projection_class_embeddings_input_dim"),
                   conditioning_channels=int(d.get("conditioning_channels", 3)),
                   conditioning_embedding_out_channels=tuple(d.get("conditioning_embedding_out_channels",
                                                                   (16, 32, 96, 256))),
                   global_pool_conditions=bool(d.get("global_pool_conditions", False)),
                   bgr_conditioning=order == "bgr", source=source)


def _block_types(d: Dict[str, Any], source: str, controlnet: bool):
    """(addition_embed_type, down, up and mid block types) of a config dict, checked against what
    the UNet implements; ControlNets have no up blocks."""
    for k, default in _UNSUPPORTED.items():
        if d.get(k, default) != default:
            raise ConfigError(f"{source}: {k}={d[k]!r} is not supported by sculptjax's UNet "
                              f"(only {default!r})")
    aet = d.get("addition_embed_type")
    if aet not in (None, "text_time"):
        raise ConfigError(f"{source}: addition_embed_type={aet!r} is not supported (None or 'text_time')")
    down_types = tuple(d.get("down_block_types", ("CrossAttnDownBlock2D",) * 3 + ("DownBlock2D",)))
    n = len(down_types)
    up_types = () if controlnet else tuple(d.get("up_block_types", ("UpBlock2D",) + ("CrossAttnUpBlock2D",) * 3))
    if not controlnet:
        if len(up_types) != n:
            raise ConfigError(f"{source}: {len(up_types)} up blocks for {n} down blocks")
    for t in down_types:
        if t not in _DOWN:
            raise ConfigError(f"{source}: unknown down block type {t!r} (known: {sorted(_DOWN)})")
    for t in up_types:
        if t not in _UP:
            raise ConfigError(f"{source}: unknown up block type {t!r} (known: {sorted(_UP)})")
    mid_type = d.get("mid_block_type", "UNetMidBlock2DCrossAttn")
    if mid_type not in _MID:
        raise ConfigError(f"{source}: unknown mid block type {mid_type!r} (known: {sorted(k for k in _MID if k)})")
    return aet, down_types, up_types, mid_type


def _layer_counts(v, layers: int) -> tuple:
    """Transformer layers per resnet layer: a tuple as given, or an int repeated ``layers`` times."""
    return tuple(v) if isinstance(v, tuple) else (int(v),) * layers


def _up_blocks(up_types, boc, heads, lpb, rtl, oca, out_scale: float, common: dict) -> list:
    """BlockSpecs of the up path: blocks mirror the down path (reversed channels, heads and
    layer counts; ``rtl`` the transformer layers in up order), one more layer each for the skip."""
    n = len(boc)
    rboc, rheads, rlpb, roca = boc[::-1], heads[::-1], lpb[::-1], oca[::-1]
    up = []
    for i, t in enumerate(up_types):
        out_c, in_c = rboc[i], rboc[min(i + 1, n - 1)]
        layers = rlpb[i] + 1
        skip = tuple(in_c if j == layers - 1 else out_c for j in range(layers))
        up.append(BlockSpec(cross=_UP[t], num_layers=layers, out_channels=out_c,
                            transformer_layers=_layer_counts(rtl[i] if not isinstance(rtl[i], list) else tuple(rtl[i]),
                                                             layers),
                            heads=rheads[i], resample=i < n - 1, skip_channels=skip,
                            only_cross_attention=bool(roca[i]), output_scale_factor=out_scale, **common))
    return up

