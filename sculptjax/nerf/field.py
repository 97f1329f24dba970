"""The NeRF field: a hash-grid encoded implicit volume with density and albedo heads.

Follows threestudio's ``implicit-volume`` geometry used by the official Image Sculpting run:
points inside the cube [-r, r]^3 are mapped to [0, 1]^3, hash-encoded (Müller et al. 2022), and
fed to two small ReLU MLPs, one for the raw density and one for the albedo.

    sigma(x)  = softplus(raw(x) + b(x))                 density, with the Magic3D blob bias
    b(x)      = blob_scale · (1 - |x| / blob_std)       (threestudio "blob_magic3d")
    albedo(x) = sigmoid(mlp_albedo(enc(x)))
    n(x)      = -∇_x sigma / |∇_x sigma|                analytic normals (outward)

``field_fn(params, points) -> (density (N,), albedo (N, 3))`` is the field interface of
``sculptjax.extract``; build it with ``make_field_fn(cfg)``.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, Dict, Optional, Tuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.errors import ConfigError
from sculptjax.nerf.hash_encoding import HashEncodingConfig, hash_encode, init_hash_encoding

__all__ = ["FieldConfig", "init_field", "field_apply", "field_with_normals", "make_field_fn"]

Params = Dict[str, object]


@dataclasses.dataclass(frozen=True)
class FieldConfig:
    """Field hyper-parameters (defaults: the official zero123 config)."""

    radius: float = 2.0
    encoding: HashEncodingConfig = HashEncodingConfig()
    mlp_width: int = 64
    mlp_hidden_layers: int = 2
    blob_scale: float = 10.0
    blob_std: float = 0.5

    def __post_init__(self):
        if self.radius <= 0:
            raise ConfigError(f"field.radius must be positive, got {self.radius}")
        if self.mlp_width < 1 or self.mlp_hidden_layers < 0:
            raise ConfigError("field: mlp_width must be >= 1 and mlp_hidden_layers >= 0")
        if self.blob_std <= 0:
            raise ConfigError(f"field.blob_std must be positive, got {self.blob_std}")


def _init_mlp(key, sizes) -> list:
    layers = []
    for k, (a, b) in zip(jax.random.split(key, len(sizes) - 1), zip(sizes[:-1], sizes[1:])):
        # He-uniform for ReLU layers (tcnn's VanillaMLP uses a similar fan-in scaled uniform)
        lim = jnp.sqrt(6.0 / a)
        layers.append({"kernel": jax.random.uniform(k, (a, b), jnp.float32, -lim, lim),
                       "bias": jnp.zeros((b,), jnp.float32)})
    return layers


def _mlp(layers, h):
    for i, layer in enumerate(layers):
        h = h @ layer["kernel"] + layer["bias"]
        if i < len(layers) - 1:
            h = jax.nn.relu(h)
    return h


def init_field(key, cfg: FieldConfig) -> Params:
    """Parameters: {'table': (R, F) hash table, 'density': [layers], 'albedo': [layers]}."""
    k1, k2, k3 = jax.random.split(key, 3)
    d_in = cfg.encoding.n_output_dims
    hidden = [cfg.mlp_width] * cfg.mlp_hidden_layers
    return {
        "table": init_hash_encoding(k1, cfg.encoding),
        "density": _init_mlp(k2, [d_in, *hidden, 1]),
        "albedo": _init_mlp(k3, [d_in, *hidden, 3]),
    }


def _blob_bias(points, cfg: FieldConfig):
    r = jnp.sqrt(jnp.sum(points * points, axis=-1) + 1e-12)
    return jnp.float32(cfg.blob_scale) * (1.0 - r / jnp.float32(cfg.blob_std))


def _density(params: Params, points: Float[Array, "N 3"], cfg: FieldConfig
             ) -> Tuple[Float[Array, "N"], Float[Array, "N LF"]]:
    """sigma (N,), 0 outside the bound, and the hash encoding of the points (N, L·F)."""
    r = jnp.float32(cfg.radius)
    x01 = (points + r) / (2.0 * r)
    enc = hash_encode(params["table"], x01, cfg.encoding)
    raw = _mlp(params["density"], enc)[:, 0]
    sigma = jax.nn.softplus(raw + _blob_bias(points, cfg))
    inside = jnp.all(jnp.abs(points) <= r, axis=-1)
    return jnp.where(inside, sigma, 0.0), enc


def _albedo(params: Params, enc: Float[Array, "N LF"]) -> Float[Array, "N 3"]:
    return jax.nn.sigmoid(_mlp(params["albedo"], enc))


def field_apply(params: Params, points: Float[Array, "N 3"], cfg: FieldConfig
                ) -> Tuple[Float[Array, "N"], Float[Array, "N 3"]]:
    """Density sigma >= 0 (N,) and albedo in (0, 1) (N, 3) at world points (N, 3).

    Points outside the cube [-radius, radius]^3 get density 0 (the field's bound).
    """
    sigma, enc = _density(params, points, cfg)
    return sigma, _albedo(params, enc)


def field_with_normals(params: Params, points: Float[Array, "N 3"], cfg: FieldConfig,
                       n_albedo: Optional[int] = None
                       ) -> Tuple[Float[Array, "N"], Float[Array, "A 3"], Float[Array, "N 3"]]:
    """Density (N,), albedo (A, 3) and unit analytic normals -∇sigma/|∇sigma| (N, 3).

    The normals are differentiable w.r.t. the parameters (second-order autodiff through the
    hash grid), so normal regularisers train the field. ``n_albedo``: the albedo of the first A
    points only (default all N), when the others are there for their normals.
    """
    # the encoding as an auxiliary output: only sigma is differentiated w.r.t. the points
    sigma, vjp, enc = jax.vjp(lambda p: _density(params, p, cfg), points, has_aux=True)
    (grad,) = vjp(jnp.ones_like(sigma))
    n = -grad
    n = n / jnp.sqrt(jnp.sum(n * n, axis=-1, keepdims=True) + 1e-20)
    return sigma, _albedo(params, enc if n_albedo is None else enc[:n_albedo]), n


def make_field_fn(cfg: FieldConfig) -> Callable:
    """``field_fn(params, points (N, 3)) -> (density (N,), albedo (N, 3))`` for ``sculptjax.extract``."""
    return functools.partial(field_apply, cfg=cfg)
