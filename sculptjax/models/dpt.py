"""DPT (MiDaS v3: DPT-Large and DPT-Hybrid) in Flax, as transformers' ``DPTForDepthEstimation``.

Ranftl et al. 2021, "Vision Transformers for Dense Prediction", Sec. 3 / Fig. 1:

* encoder: ViT tokens t^l at layers l in ``backbone_out_indices`` (DPT-Hybrid: the first two taps
  are ResNet feature maps at strides 4 and 8, the ViT runs on stride-16 ResNet features);
* Reassemble_s^D (eq. 2-4): Read (readout 'project': MLP([t_i; t_cls])) -> Concatenate to an
  (H/p, W/p) map -> Resample_s (1x1 conv to D channels, then transposed conv for s > 1, strided
  3x3 conv for s < 1);
* Fusion: RefineNet-style residual conv units, bilinear x2 upsampling (align_corners=True);
* head: conv 3x3 -> x2 upsample -> conv 3x3 -> ReLU -> conv 1x1 -> ReLU: relative inverse depth
  (disparity, "MiDaS output") at the input resolution.

Notation: B batch, H W input size, p = 16 patch size, D ViT width, F fusion width.
The module tree mirrors the on-disk transformers names (``dpt.encoder.layer.0...``, ``neck...``,
``head.head.0``). Position embeddings are resampled bilinearly (as transformers'
``_resize_pos_embed``) so any H, W divisible by p works; the reference hybrid accepts only its
configured ``image_size``.
"""

from __future__ import annotations

import dataclasses
from typing import Optional, Tuple

import flax.linen as nn
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.errors import ConfigError, InputError
from sculptjax.models.bit import BitBackbone, BitConfig
from sculptjax.models.layers import Conv, Dense, LayerNorm, StoredParams
from sculptjax.models.vit import ViTConfig, ViTEncoder, activation, interpolate_pos_embed, resize_torch

__all__ = ["DPTConfig", "DPTForDepthEstimation", "load_midas"]


@dataclasses.dataclass(frozen=True)
class DPTConfig:
    """The fields of transformers' ``DPTConfig`` the depth model needs (defaults: DPT-Hybrid MiDaS)."""

    hidden_size: int = 768
    num_hidden_layers: int = 12
    num_attention_heads: int = 12
    intermediate_size: int = 3072
    hidden_act: str = "gelu"
    layer_norm_eps: float = 1e-12
    image_size: int = 384
    patch_size: int = 16
    num_channels: int = 3
    qkv_bias: bool = True
    is_hybrid: bool = True
    backbone_out_indices: Tuple[int, ...] = (2, 5, 8, 11)
    readout_type: str = "project"
    reassemble_factors: Tuple[float, ...] = (1, 1, 1, 0.5)
    neck_hidden_sizes: Tuple[int, ...] = (256, 512, 768, 768)
    fusion_hidden_size: int = 256
    head_in_index: int = -1
    use_batch_norm_in_fusion_residual: bool = False
    use_bias_in_fusion_residual: Optional[bool] = None
    add_projection: bool = False
    neck_ignore_stages: Tuple[int, ...] = (0, 1)
    backbone: Optional[BitConfig] = BitConfig()

    @classmethod
    def from_dict(cls, d: dict) -> "DPTConfig":
        kw = {f.name: d[f.name] for f in dataclasses.fields(cls) if f.name in d and f.name != "backbone"}
        for k in ("backbone_out_indices", "reassemble_factors", "neck_hidden_sizes", "neck_ignore_stages"):
            if kw.get(k) is not None:
                kw[k] = tuple(kw[k])
        hybrid = bool(d.get("is_hybrid", False))
        kw["is_hybrid"] = hybrid
        bb = d.get("backbone_config")
        if hybrid:
            bb = dict(bb or {})
            if bb.get("model_type", "bit") != "bit":
                raise ConfigError(f"DPT-Hybrid backbone {bb.get('model_type')!r} is not supported (only 'bit')")
            kw["backbone"] = BitConfig.from_dict(bb)
            if len(kw["backbone"].out_features) != 3:
                raise ConfigError("DPT-Hybrid needs a BiT backbone with 3 output stages")
            kw.setdefault("neck_ignore_stages", (0, 1))
        else:
            if bb is not None or d.get("backbone") is not None:
                raise ConfigError("DPT with a separate (non-hybrid) backbone such as DINOv2/BEiT/Swin is not "
                                  "supported; use DPT-Large or DPT-Hybrid (Intel/dpt-large, Intel/dpt-hybrid-midas)")
            kw["backbone"] = None
            kw["neck_ignore_stages"] = ()
        n_layers = kw.get("num_hidden_layers", cls.num_hidden_layers)
        taps = kw.get("backbone_out_indices", cls.backbone_out_indices)
        n_neck = len(kw.get("neck_hidden_sizes", cls.neck_hidden_sizes))
        if max(taps) >= n_layers or len(taps) != n_neck:
            raise ConfigError(f"DPT backbone_out_indices {list(taps)} must name {n_neck} of the "
                              f"{n_layers} ViT layers (one per neck_hidden_sizes entry)")
        if kw.get("readout_type", "project") not in ("project", "add", "ignore"):
            raise ConfigError(f"DPT readout_type {kw['readout_type']!r} is not 'project', 'add' or 'ignore'")
        return cls(**kw)

    def vit(self) -> ViTConfig:
        return ViTConfig(self.hidden_size, self.num_hidden_layers, self.num_attention_heads, self.intermediate_size,
                         self.hidden_act, self.layer_norm_eps, self.image_size, self.patch_size, self.num_channels,
                         self.qkv_bias)


def _conv(features, k, stride=1, pad=0, bias=True, name=None):
    return Conv(features, (k, k), strides=(stride, stride), padding=((pad, pad), (pad, pad)),
                use_bias=bias, name=name)


class ConvTransposeS(StoredParams, nn.Module):
    """torch ``ConvTranspose2d(C, C, kernel_size=s, stride=s)``: each input pixel paints an s x s block.

    Kernel layout (s, s, out, in), the converter's image of torch's (in, out, s, s).
    """

    features: int
    factor: int

    @nn.compact
    def __call__(self, x: Float[Array, "B h w C"]) -> Float[Array, "B hs ws F"]:
        s = self.factor
        w = self.param("kernel", nn.initializers.lecun_normal(), (s, s, self.features, x.shape[-1]))
        b = self.param("bias", nn.initializers.zeros, (self.features,))
        y = jnp.einsum("bhwc,ijoc->bhiwjo", x, w.astype(x.dtype))
        bsz, h, _, wd, _, o = y.shape
        return y.reshape(bsz, h * s, wd * s, o) + b.astype(x.dtype)


class BatchNormInference(StoredParams, nn.Module):
    """BatchNorm2d in eval mode: (x - running_mean) / sqrt(running_var + eps) * scale + bias."""

    eps: float = 1e-5

    @nn.compact
    def __call__(self, x):
        c = x.shape[-1]
        scale = self.param("scale", nn.initializers.ones, (c,))
        bias = self.param("bias", nn.initializers.zeros, (c,))
        mean = self.param("running_mean", nn.initializers.zeros, (c,))
        var = self.param("running_var", nn.initializers.ones, (c,))
        return (x - mean) * jax.lax.rsqrt(var + self.eps) * scale + bias


class _EmbeddingsPlain(StoredParams, nn.Module):
    cfg: DPTConfig

    @nn.compact
    def __call__(self, pixels):
        c = self.cfg
        n = (c.image_size // c.patch_size) ** 2
        cls = self.param("cls_token", nn.initializers.normal(0.02), (1, 1, c.hidden_size))
        pos = self.param("position_embeddings", nn.initializers.normal(0.02), (1, n + 1, c.hidden_size))
        x = _PatchProjection(c, name="patch_embeddings")(pixels)
        return _tokens(x, cls, pos), ()


class _PatchProjection(nn.Module):
    cfg: DPTConfig

    @nn.compact
    def __call__(self, pixels):
        p = self.cfg.patch_size
        return Conv(self.cfg.hidden_size, (p, p), strides=(p, p), padding="VALID", name="projection")(pixels)


def _tokens(x, cls, pos):
    b, h, w, d = x.shape
    x = jnp.concatenate([jnp.broadcast_to(cls.astype(x.dtype), (b, 1, d)), x.reshape(b, h * w, d)], axis=1)
    return x + interpolate_pos_embed(pos, (h, w), method="bilinear").astype(x.dtype)


class _EmbeddingsHybrid(StoredParams, nn.Module):
    cfg: DPTConfig

    @nn.compact
    def __call__(self, pixels):
        c = self.cfg
        n = (c.image_size // c.patch_size) ** 2
        feats = BitBackbone(c.backbone, name="backbone")(pixels)
        x = Conv(c.hidden_size, (1, 1), name="projection")(feats[-1])
        if x.shape[1:3] != (pixels.shape[1] // c.patch_size, pixels.shape[2] // c.patch_size):
            raise InputError(f"DPT-Hybrid backbone gives a {x.shape[1:3]} grid for a {pixels.shape[1:3]} input; "
                             f"the input must be divisible by {c.patch_size}")
        cls = self.param("cls_token", nn.initializers.normal(0.02), (1, 1, c.hidden_size))
        pos = self.param("position_embeddings", nn.initializers.normal(0.02), (1, n + 1, c.hidden_size))
        return _tokens(x, cls, pos), (feats[0], feats[1])


class _DPTModel(nn.Module):
    cfg: DPTConfig

    @nn.compact
    def __call__(self, pixels):
        c = self.cfg
        emb_cls = _EmbeddingsHybrid if c.is_hybrid else _EmbeddingsPlain
        x, residual_maps = emb_cls(c, name="embeddings")(pixels)
        outs = ViTEncoder(c.vit(), name="encoder")(x)
        # DPTModel's final LayerNorm feeds only the pooled output, not the depth neck.
        LayerNorm(c.layer_norm_eps, dtype=None, name="layernorm")(outs[-1][:, :1])
        if c.is_hybrid:
            return list(residual_maps) + [outs[i] for i in c.backbone_out_indices[2:]]
        return [outs[i] for i in c.backbone_out_indices]


class _ReassembleLayer(nn.Module):
    channels: int
    factor: float

    @nn.compact
    def __call__(self, x):
        x = Conv(self.channels, (1, 1), name="projection")(x)
        if self.factor > 1:
            return ConvTransposeS(self.channels, int(self.factor), name="resize")(x)
        if self.factor < 1:
            return _conv(self.channels, 3, int(1 / self.factor), 1, name="resize")(x)
        return x


class _ReassembleStage(nn.Module):
    cfg: DPTConfig

    @nn.compact
    def __call__(self, hidden, grid):
        c = self.cfg
        out = []
        for i, h in enumerate(hidden):
            if i in c.neck_ignore_stages:
                out.append(h)
                continue
            cls, tok = h[:, 0], h[:, 1:]
            b, n, d = tok.shape
            if c.readout_type == "project":
                tok = jnp.concatenate([tok, jnp.broadcast_to(cls[:, None], tok.shape)], axis=-1)
                tok = Dense(d, name=f"readout_projects_{i}_0")(tok)
                tok = activation(c.hidden_act)(tok)
            elif c.readout_type == "add":
                tok = tok + cls[:, None]
            x = tok.reshape(b, grid[0], grid[1], d)
            out.append(_ReassembleLayer(c.neck_hidden_sizes[i], c.reassemble_factors[i], name=f"layers_{i}")(x))
        return out


class _PreActResidual(nn.Module):
    cfg: DPTConfig

    @nn.compact
    def __call__(self, x):
        c = self.cfg
        bn = bool(c.use_batch_norm_in_fusion_residual)
        bias = c.use_bias_in_fusion_residual if c.use_bias_in_fusion_residual is not None else not bn
        h = _conv(c.fusion_hidden_size, 3, 1, 1, bias, name="convolution1")(jax.nn.relu(x))
        if bn:
            h = BatchNormInference(name="batch_norm1")(h)
        h = _conv(c.fusion_hidden_size, 3, 1, 1, bias, name="convolution2")(jax.nn.relu(h))
        if bn:
            h = BatchNormInference(name="batch_norm2")(h)
        return h + x


class _FusionLayer(nn.Module):
    cfg: DPTConfig

    @nn.compact
    def __call__(self, x, residual=None):
        res1 = _PreActResidual(self.cfg, name="residual_layer1")
        if residual is not None:
            if residual.shape != x.shape:
                residual = resize_torch(residual, x.shape[1:3], "bilinear", align_corners=False)
            x = x + res1(residual)
        else:  # torch builds residual_layer1 for every fusion layer; the first one never uses it
            res1(x)
        x = _PreActResidual(self.cfg, name="residual_layer2")(x)
        x = resize_torch(x, (2 * x.shape[1], 2 * x.shape[2]), "bilinear", align_corners=True)
        return Conv(self.cfg.fusion_hidden_size, (1, 1), name="projection")(x)


class _FusionStage(nn.Module):
    cfg: DPTConfig

    @nn.compact
    def __call__(self, feats):
        fused, outs = None, []
        for i, f in enumerate(feats[::-1]):
            fused = _FusionLayer(self.cfg, name=f"layers_{i}")(f, fused) if fused is None else \
                _FusionLayer(self.cfg, name=f"layers_{i}")(fused, f)
            outs.append(fused)
        return outs


class _Neck(nn.Module):
    cfg: DPTConfig

    @nn.compact
    def __call__(self, hidden, grid):
        c = self.cfg
        hidden = _ReassembleStage(c, name="reassemble_stage")(hidden, grid)
        feats = [_conv(c.fusion_hidden_size, 3, 1, 1, False, name=f"convs_{i}")(h) for i, h in enumerate(hidden)]
        return _FusionStage(c, name="fusion_stage")(feats)


class _Head(nn.Module):
    cfg: DPTConfig

    @nn.compact
    def __call__(self, x):
        c = self.cfg
        if c.add_projection:
            x = jax.nn.relu(_conv(256, 3, 1, 1, name="projection")(x))
        f = c.fusion_hidden_size
        x = _conv(f // 2, 3, 1, 1, name="head_0")(x)
        x = resize_torch(x, (2 * x.shape[1], 2 * x.shape[2]), "bilinear", align_corners=True)
        x = jax.nn.relu(_conv(32, 3, 1, 1, name="head_2")(x))
        return jax.nn.relu(_conv(1, 1, name="head_4")(x))[..., 0]


class DPTForDepthEstimation(nn.Module):
    """pixels (DPT-normalised, NHWC) -> predicted relative inverse depth (B, H, W), >= 0."""

    cfg: DPTConfig

    @nn.compact
    def __call__(self, pixels: Float[Array, "B H W C"]) -> Float[Array, "B H W"]:
        c = self.cfg
        p = c.patch_size
        if pixels.ndim != 4 or pixels.shape[1] % p or pixels.shape[2] % p:
            raise InputError(f"DPT input must be (B, H, W, {c.num_channels}) with H, W divisible by {p}; "
                             f"got {pixels.shape}")
        grid = (pixels.shape[1] // p, pixels.shape[2] // p)
        hidden = _DPTModel(c, name="dpt")(pixels)
        feats = _Neck(c, name="neck")(hidden, grid)
        return _Head(c, name="head")(feats[c.head_in_index])


def load_midas(path="Intel/dpt-hybrid-midas", *, dtype=jnp.float32, allow_pickle: bool = False,
               variant: Optional[str] = None):
    """Load a transformers DPT depth folder -> ``(DPTForDepthEstimation, params)``.

    ``path``: a ``DPTForDepthEstimation`` folder (model_type 'dpt'; DPT-Hybrid ``Intel/dpt-hybrid-midas``
    by default, DPT-Large ``Intel/dpt-large`` also works) or a cached repo id.
    ``allow_pickle``: also read a ``pytorch_model.bin`` (torch ``weights_only=True``) when the folder
    has no safetensors; ``variant='fp16'`` reads ``model.fp16.safetensors``. ``dtype``: a dtype or a
    precision name. Raises MissingWeightsError (layout + repo id) or WeightsError (wrong model type,
    bad keys).
    """
    from sculptjax.models.vision_loading import convert_state_dict, load_hf_folder
    from sculptjax.models.vit import vit_key_to_disk

    cfg_dict, sd, where = load_hf_folder(path, "Intel/dpt-hybrid-midas", ("dpt",), "DPTForDepthEstimation",
                                         allow_pickle=allow_pickle, variant=variant)
    cfg = DPTConfig.from_dict(cfg_dict)
    module = DPTForDepthEstimation(cfg)

    def key_map(k: str) -> Optional[str]:
        if k.startswith("dpt.") and not k.startswith("dpt.embeddings."):
            new = vit_key_to_disk(k[4:])
            return None if new is None else "dpt." + new
        return k

    params = convert_state_dict(module, sd, (1, cfg.image_size, cfg.image_size, cfg.num_channels), where,
                                key_map=key_map, ignore=(r".*num_batches_tracked", r"auxiliary_head\..*"),
                                dtype=dtype)
    return module, params
