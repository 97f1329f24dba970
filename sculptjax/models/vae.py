"""diffusers ``AutoencoderKL`` (Rombach et al. 2022, the LDM/SD/SDXL image autoencoder) in Flax, NHWC.

Notation: x (B, H, W, 3) image in [-1, 1]; z (B, H/f, W/f, c) latent, f = 2^(len(block_out_channels)-1)
(8 for SD/SDXL), c = ``latent_channels``. The encoder gives the posterior q(z|x) = N(mu, diag sigma²)
(LDM sec. 3.1; diffusers' ``DiagonalGaussianDistribution``: log sigma² clipped to [-30, 20]).
The diffusion model works on ``scaling_factor · (z - shift_factor)`` (``to_diffusion_latent``);
the decoder inverts that (``from_diffusion_latent``) first.

The flax module tree mirrors diffusers' torch names (``encoder.down_blocks.0.resnets.1.conv1``,
``decoder.mid_block.attentions.0.to_q``, ``quant_conv``), so weights convert mechanically
(``sculptjax.models.convert``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import NamedTuple, Optional, Tuple

import flax.linen as nn
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.errors import ConfigError, InputError
from sculptjax.io.config_json import check_config_types, read_config_json
from sculptjax.models.attention import scaled_dot_product_attention
from sculptjax.models.layers import Dense, Downsample2D, GroupNorm, Upsample2D, activation, conv2d
from sculptjax.models.resnet import ResnetBlock2D
from sculptjax.precision import to_float32

__all__ = ["VAEConfig", "AutoencoderKL", "DiagonalGaussian", "vae_encode", "vae_decode",
           "to_diffusion_latent", "from_diffusion_latent", "encode_diffusion_latent", "decode_diffusion_latent",
           "load_vae", "read_vae_config"]

# diffusers renamed the VAE attention parameters (query/key/value/proj_attn -> to_q/...); old files
# (e.g. many SD 1.x checkpoints) still carry the old names, which diffusers maps on load too.
_LEGACY_ATTN = {".query.": ".to_q.", ".key.": ".to_k.", ".value.": ".to_v.", ".proj_attn.": ".to_out.0."}


# The type of every config.json field VAEConfig reads (sculptjax.io.config_json kinds).
_VAE_KINDS = {
    "in_channels": "int", "out_channels": "int", "down_block_types": "strs", "up_block_types": "strs",
    "block_out_channels": "ints", "layers_per_block": "int", "act_fn": "str", "latent_channels": "int",
    "norm_num_groups": "int", "sample_size": "int|ints", "scaling_factor": "num", "shift_factor": "num|null",
    "latents_mean": "nums|null", "latents_std": "nums|null", "force_upcast": "bool",
    "use_quant_conv": "bool", "use_post_quant_conv": "bool", "mid_block_add_attention": "bool",
}


@dataclasses.dataclass(frozen=True)
class VAEConfig:
    """The fields of a diffusers ``AutoencoderKL`` ``config.json`` (diffusers' defaults)."""

    in_channels: int = 3
    out_channels: int = 3
    down_block_types: Tuple[str, ...] = ("DownEncoderBlock2D",)
    up_block_types: Tuple[str, ...] = ("UpDecoderBlock2D",)
    block_out_channels: Tuple[int, ...] = (64,)
    layers_per_block: int = 1
    act_fn: str = "silu"
    latent_channels: int = 4
    norm_num_groups: int = 32
    sample_size: int = 32
    scaling_factor: float = 0.18215
    shift_factor: Optional[float] = None
    latents_mean: Optional[Tuple[float, ...]] = None
    latents_std: Optional[Tuple[float, ...]] = None
    force_upcast: bool = True
    use_quant_conv: bool = True
    use_post_quant_conv: bool = True
    mid_block_add_attention: bool = True

    @classmethod
    def from_dict(cls, d, source: str = "VAE config") -> "VAEConfig":
        """From a ``config.json`` dict; an unknown block type or a wrong type raises ConfigError."""
        check_config_types(d, _VAE_KINDS, source)
        if d.get("_class_name", "AutoencoderKL") != "AutoencoderKL":
            raise ConfigError(f"{source}: _class_name is {d['_class_name']!r}, expected 'AutoencoderKL'")
        fields = {f.name for f in dataclasses.fields(cls)}
        kw = {}
        for k, v in d.items():
            if k not in fields:
                continue
            if k in ("down_block_types", "up_block_types", "block_out_channels"):
                v = tuple(v)
            elif k in ("latents_mean", "latents_std") and v is not None:
                v = tuple(float(a) for a in v)
            elif k == "sample_size" and isinstance(v, (list, tuple)):
                v = int(v[0])
            kw[k] = v
        cfg = cls(**kw)
        for t in cfg.down_block_types:
            if t != "DownEncoderBlock2D":
                raise ConfigError(f"{source}: down_block_types has unknown block type {t!r} "
                                  "(AutoencoderKL supports 'DownEncoderBlock2D')")
        for t in cfg.up_block_types:
            if t != "UpDecoderBlock2D":
                raise ConfigError(f"{source}: up_block_types has unknown block type {t!r} "
                                  "(AutoencoderKL supports 'UpDecoderBlock2D')")
        if not (len(cfg.down_block_types) == len(cfg.up_block_types) == len(cfg.block_out_channels)):
            raise ConfigError(f"{source}: down_block_types, up_block_types and block_out_channels differ in length")
        for key in ("layers_per_block", "latent_channels", "norm_num_groups", "in_channels", "out_channels"):
            if not isinstance(getattr(cfg, key), int) or isinstance(getattr(cfg, key), bool):
                raise ConfigError(f"{source}: key {key!r} should be int, got {getattr(cfg, key)!r}")
        activation(cfg.act_fn)  # raises ConfigError for an unknown activation
        return cfg

    @property
    def downscale(self) -> int:
        """f: image pixels per latent pixel along each axis."""
        return 2 ** (len(self.block_out_channels) - 1)


class DiagonalGaussian(NamedTuple):
    """q(z|x): ``mean`` and ``logvar`` (B, h, w, c), logvar already clipped to [-30, 20]."""

    mean: jax.Array
    logvar: jax.Array

    @property
    def std(self) -> jax.Array:
        return jnp.exp(0.5 * self.logvar)

    def sample(self, key: jax.Array) -> jax.Array:
        """z = mean + std · n, n ~ N(0, I) drawn with the explicit ``key``."""
        return self.mean + self.std * jax.random.normal(key, self.mean.shape, self.mean.dtype)

    def mode(self) -> jax.Array:
        return self.mean

    def kl(self) -> jax.Array:
        """KL(q || N(0, I)) per batch element, summed over h, w, c (diffusers' ``kl``)."""
        var = jnp.exp(self.logvar)
        return 0.5 * jnp.sum(self.mean ** 2 + var - 1.0 - self.logvar, axis=(1, 2, 3))


class VAEAttention(nn.Module):
    """The VAE mid-block self-attention: one head over all H·W positions, GroupNorm first,
    residual added (diffusers ``Attention(residual_connection=True)``). (B,H,W,C) -> same."""

    channels: int
    groups: int
    eps: float = 1e-6
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: Float[Array, "B H W C"]) -> Float[Array, "B H W C"]:
        B, H, W, C = x.shape
        h = GroupNorm(self.groups, self.eps, self.dtype, name="group_norm")(x).reshape(B, H * W, C)
        q = Dense(C, dtype=self.dtype, name="to_q")(h)
        k = Dense(C, dtype=self.dtype, name="to_k")(h)
        v = Dense(C, dtype=self.dtype, name="to_v")(h)
        o = scaled_dot_product_attention(q[:, :, None], k[:, :, None], v[:, :, None])[:, :, 0]
        o = Dense(C, dtype=self.dtype, name="to_out_0")(o)
        return x + o.reshape(B, H, W, C)


class _MidBlock(nn.Module):
    channels: int
    groups: int
    act_fn: str
    add_attention: bool
    dtype: jnp.dtype

    @nn.compact
    def __call__(self, x):
        res = lambda i: ResnetBlock2D(self.channels, self.groups, 1e-6, self.act_fn, dtype=self.dtype,  # noqa: E731
                                      name=f"resnets_{i}")
        x, _ = res(0)(x, None)
        if self.add_attention:
            x = VAEAttention(self.channels, self.groups, 1e-6, self.dtype, name="attentions_0")(x)
        x, _ = res(1)(x, None)
        return x


class _EncoderBlock(nn.Module):
    out_channels: int
    num_layers: int
    groups: int
    act_fn: str
    downsample: bool
    dtype: jnp.dtype

    @nn.compact
    def __call__(self, x):
        for j in range(self.num_layers):
            x, _ = ResnetBlock2D(self.out_channels, self.groups, 1e-6, self.act_fn, dtype=self.dtype,
                                 name=f"resnets_{j}")(x, None)
        if self.downsample:
            x = Downsample2D(self.out_channels, padding=0, dtype=self.dtype, name="downsamplers_0")(x)
        return x


class _DecoderBlock(nn.Module):
    out_channels: int
    num_layers: int
    groups: int
    act_fn: str
    upsample: bool
    dtype: jnp.dtype

    @nn.compact
    def __call__(self, x):
        for j in range(self.num_layers):
            x, _ = ResnetBlock2D(self.out_channels, self.groups, 1e-6, self.act_fn, dtype=self.dtype,
                                 name=f"resnets_{j}")(x, None)
        if self.upsample:
            x = Upsample2D(self.out_channels, dtype=self.dtype, name="upsamplers_0")(x)
        return x


class Encoder(nn.Module):
    """(B, H, W, in_channels) -> (B, H/f, W/f, 2c) (mean ‖ logvar, before ``quant_conv``)."""

    cfg: VAEConfig
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x):
        cfg = self.cfg
        ch = cfg.block_out_channels
        x = conv2d(ch[0], 3, dtype=self.dtype, name="conv_in")(x)
        for i, c in enumerate(ch):
            x = _EncoderBlock(c, cfg.layers_per_block, cfg.norm_num_groups, cfg.act_fn, i < len(ch) - 1,
                              self.dtype, name=f"down_blocks_{i}")(x)
        x = _MidBlock(ch[-1], cfg.norm_num_groups, cfg.act_fn, cfg.mid_block_add_attention, self.dtype,
                      name="mid_block")(x)
        x = GroupNorm(cfg.norm_num_groups, 1e-6, self.dtype, name="conv_norm_out")(x)
        x = activation(cfg.act_fn)(x)
        return conv2d(2 * cfg.latent_channels, 3, dtype=self.dtype, name="conv_out")(x)


class Decoder(nn.Module):
    """(B, h, w, c) -> (B, h·f, w·f, out_channels) (after ``post_quant_conv``)."""

    cfg: VAEConfig
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, z):
        cfg = self.cfg
        rev = tuple(reversed(cfg.block_out_channels))
        x = conv2d(rev[0], 3, dtype=self.dtype, name="conv_in")(z)
        x = _MidBlock(rev[0], cfg.norm_num_groups, cfg.act_fn, cfg.mid_block_add_attention, self.dtype,
                      name="mid_block")(x)
        for i, c in enumerate(rev):
            x = _DecoderBlock(c, cfg.layers_per_block + 1, cfg.norm_num_groups, cfg.act_fn, i < len(rev) - 1,
                              self.dtype, name=f"up_blocks_{i}")(x)
        x = GroupNorm(cfg.norm_num_groups, 1e-6, self.dtype, name="conv_norm_out")(x)
        x = activation(cfg.act_fn)(x)
        return conv2d(cfg.out_channels, 3, dtype=self.dtype, name="conv_out")(x)


class AutoencoderKL(nn.Module):
    """diffusers ``AutoencoderKL``. ``__call__(x)`` = decode(posterior mean), for ``init``.

    Methods (use with ``module.apply({'params': p}, x, method=...)``, or the ``vae_*`` functions):
    ``encode(x) -> DiagonalGaussian``; ``decode(z) -> image`` (raw latent z, not scaled).
    """

    cfg: VAEConfig
    dtype: jnp.dtype = jnp.float32

    def setup(self):
        c = self.cfg.latent_channels
        self.encoder = Encoder(self.cfg, self.dtype)
        self.decoder = Decoder(self.cfg, self.dtype)
        if self.cfg.use_quant_conv:
            self.quant_conv = conv2d(2 * c, 1, dtype=self.dtype)
        if self.cfg.use_post_quant_conv:
            self.post_quant_conv = conv2d(c, 1, dtype=self.dtype)

    def encode(self, x: Float[Array, "B H W Ci"]) -> DiagonalGaussian:
        """Posterior of x (B, H, W, in_channels) in [-1, 1]; mean/logvar (B, H/f, W/f, c)."""
        h = self.encoder(x)
        if self.cfg.use_quant_conv:
            h = self.quant_conv(h)
        mean, logvar = jnp.split(h, 2, axis=-1)
        return DiagonalGaussian(mean, jnp.clip(logvar, -30.0, 20.0))

    def decode(self, z: Float[Array, "B h w c"]) -> Float[Array, "B H W Co"]:
        """Image (B, h·f, w·f, out_channels), nominally in [-1, 1], from raw latent z."""
        if self.cfg.use_post_quant_conv:
            z = self.post_quant_conv(z)
        return self.decoder(z)

    def __call__(self, x):
        return self.decode(self.encode(x).mean)


def to_diffusion_latent(cfg: VAEConfig, z: jax.Array) -> jax.Array:
    """The latent the UNet sees: scaling_factor · (z - shift_factor) (diffusers' pipelines)."""
    if cfg.shift_factor is not None:
        z = z - jnp.asarray(cfg.shift_factor, z.dtype)
    return z * jnp.asarray(cfg.scaling_factor, z.dtype)


def from_diffusion_latent(cfg: VAEConfig, z: jax.Array) -> jax.Array:
    """Inverse of ``to_diffusion_latent``: z / scaling_factor + shift_factor."""
    z = z / jnp.asarray(cfg.scaling_factor, z.dtype)
    if cfg.shift_factor is not None:
        z = z + jnp.asarray(cfg.shift_factor, z.dtype)
    return z


def vae_encode(module: AutoencoderKL, params, x: Float[Array, "B H W Ci"]) -> DiagonalGaussian:
    """Posterior q(z|x) of images x in [-1, 1] (raw latent space; see ``to_diffusion_latent``);
    the encoder runs in the module's dtype, mean and logvar come back in float32."""
    f = module.cfg.downscale
    if x.ndim != 4 or x.shape[-1] != module.cfg.in_channels or x.shape[1] % f or x.shape[2] % f:
        raise InputError(f"vae_encode: expected (B, H, W, {module.cfg.in_channels}) with H, W multiples of {f}, "
                         f"got {x.shape}")
    post = module.apply({"params": params}, x, method=AutoencoderKL.encode)
    return DiagonalGaussian(*(to_float32(a) for a in post))  # latents are float32 whatever the precision


def vae_decode(module: AutoencoderKL, params, z: Float[Array, "B h w c"]) -> Float[Array, "B H W Co"]:
    """Decode raw latents z (B, h, w, c) -> images (B, h·f, w·f, out_channels) in about [-1, 1],
    float32 (the decoder runs in the module's dtype)."""
    if z.ndim != 4 or z.shape[-1] != module.cfg.latent_channels:
        raise InputError(f"vae_decode: expected (B, h, w, {module.cfg.latent_channels}), got {z.shape}")
    return to_float32(module.apply({"params": params}, z, method=AutoencoderKL.decode))


def encode_diffusion_latent(module: AutoencoderKL, params, x: Float[Array, "B H W Ci"]) -> Float[Array, "B h w c"]:
    """The latents the UNet sees of images x in [-1, 1]: the scaled posterior mean (diffusers'
    img2img / inpainting pipelines with a deterministic encoding)."""
    return to_diffusion_latent(module.cfg, vae_encode(module, params, x).mean)


def decode_diffusion_latent(module: AutoencoderKL, params, z: Float[Array, "B h w c"]) -> Float[Array, "B H W Co"]:
    """Images, nominally in [-1, 1], of the latents the UNet sees: ``vae_decode`` after undoing the scaling."""
    return vae_decode(module, params, from_diffusion_latent(module.cfg, z))


def read_vae_config(folder) -> VAEConfig:
    """VAEConfig from ``folder/config.json``."""
    p = Path(folder) / "config.json"
    return VAEConfig.from_dict(read_config_json(p, "VAE config"), source=str(p))


def _legacy_key(k: str) -> str:
    if ".attentions." in k:
        for old, new in _LEGACY_ATTN.items():
            k = k.replace(old, new)
    return k


def load_vae(path, dtype=jnp.float32, *, variant: Optional[str] = None,
             allow_pickle: bool = False) -> Tuple[AutoencoderKL, dict]:
    """Load a diffusers ``AutoencoderKL`` folder (or a pipeline folder's ``vae/``, or a cached repo id).

    -> (module, params), params and activations in ``dtype`` (a dtype or a ``sculptjax.precision``
    name). Load it in float32 under fp16 where the VAE overflows (``precision.vae_precision``;
    ``load_pipeline`` does). A missing config.json, an unknown block type, a
    missing/unexpected/mis-shaped key or a pickle file raises a sculptjax error naming it.
    """
    from sculptjax.models.convert import init_template, torch_to_flax
    from sculptjax.models.load_unet import find_component_dir, read_diffusers_weights

    from sculptjax.precision import param_dtype_of

    dtype = param_dtype_of(dtype)
    folder = find_component_dir(path, "vae")
    cfg = read_vae_config(folder)
    module = AutoencoderKL(cfg, dtype=dtype)
    f = cfg.downscale
    template = init_template(module, jax.ShapeDtypeStruct((1, f, f, cfg.in_channels), dtype))
    sd, file = read_diffusers_weights(folder, variant=variant, allow_pickle=allow_pickle)
    return module, torch_to_flax(sd, template, file=file, key_map=_legacy_key, dtype=dtype)
