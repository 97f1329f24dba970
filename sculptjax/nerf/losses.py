"""Reconstruction losses and regularisers of the official zero123 run (threestudio's Zero123 system).

Each function is pure and returns a scalar. Symbols: C rendered colour, O opacity, M mask,
w_k compositing weights, n_k sample normals, d ray direction (unit, from the camera).

    rgb          mean |C - (M·I + (1 - M)·bg)|^2          reference view, background composited
    mask         mean |O - M|^2
    orientation  sum_k w_k max(0, n_k·d)^2 / #(O > 0)     normals must not face away (Ref-NeRF eq. 10)
    sparsity     mean sqrt(O^2 + 0.01)
    opaque       BCE(O', O') with O' = clip(O, 1e-3, 1 - 1e-3)   pushes O to 0 or 1
    normal 2D    mean |N[i+1,j] - N[i,j]|^2 + mean |N[i,j+1] - N[i,j]|^2 on the composited normals
    normal 3D    mean |n(x) - n(x + eps)|_1                 eps ~ N(0, 0.01^2)

``LossWeights`` holds the lambdas as traced floats so sweeps reuse one compilation.
"""

from __future__ import annotations

from typing import Dict

import jax
import jax.numpy as jnp
from flax import struct
from jaxtyping import Array, Float

__all__ = ["LossWeights", "rgb_loss", "mask_loss", "orientation_loss", "sparsity_loss",
           "opaque_loss", "normal_smooth_2d_loss", "normal_smooth_3d_loss", "weighted_total"]


@struct.dataclass
class LossWeights:
    """Loss lambdas (defaults: the official zero123 run, see configs/reconstruct/zero123.yaml)."""

    sds: float = 0.1
    rgb: float = 500.0
    mask: float = 50.0
    normal_smooth: float = 8.0
    normal_smooth_3d: float = 8.0
    orientation: float = 1.0
    sparsity: float = 0.1
    opaque: float = 0.1

    def as_arrays(self) -> "LossWeights":
        return jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float32), self)


def rgb_loss(rgb: Float[Array, "... 3"], image: Float[Array, "... 3"], mask: Float[Array, "..."],
             background: Float[Array, "3"]) -> Float[Array, ""]:
    """MSE of the render against the image composited over the render's background by the mask."""
    m = mask[..., None]
    target = image * m + background * (1.0 - m)
    return jnp.mean((rgb - target) ** 2)


def mask_loss(opacity: Float[Array, "..."], mask: Float[Array, "..."]) -> Float[Array, ""]:
    """MSE of the accumulated opacity against the (soft) object mask."""
    return jnp.mean((opacity - mask) ** 2)


def orientation_loss(weights: Float[Array, "R S"], sample_normals: Float[Array, "R S 3"],
                     dirs: Float[Array, "R 3"], opacity: Float[Array, "R"]) -> Float[Array, ""]:
    """Penalise visible normals that point away from the camera (weights are not differentiated)."""
    dot = jnp.sum(sample_normals * dirs[:, None, :], axis=-1)
    pen = jax.lax.stop_gradient(weights) * jnp.maximum(dot, 0.0) ** 2
    count = jnp.maximum(jnp.sum((opacity > 0).astype(jnp.float32)), 1.0)
    return jnp.sum(pen) / count


def sparsity_loss(opacity: Float[Array, "..."]) -> Float[Array, ""]:
    return jnp.mean(jnp.sqrt(opacity ** 2 + 0.01))


def opaque_loss(opacity: Float[Array, "..."]) -> Float[Array, ""]:
    o = jnp.clip(opacity, 1e-3, 1.0 - 1e-3)
    return jnp.mean(-(o * jnp.log(o) + (1.0 - o) * jnp.log(1.0 - o)))


def normal_smooth_2d_loss(normal: Float[Array, "B H W 3"]) -> Float[Array, ""]:
    return jnp.mean((normal[:, 1:] - normal[:, :-1]) ** 2) + jnp.mean((normal[:, :, 1:] - normal[:, :, :-1]) ** 2)


def normal_smooth_3d_loss(normal_perturb_delta: Float[Array, "..."]) -> Float[Array, ""]:
    """Mean over samples of |n(x) - n(x + eps)|_1 / 3 (torch's elementwise L1 mean)."""
    return jnp.mean(normal_perturb_delta) / 3.0


def weighted_total(terms: Dict[str, Array], weights: LossWeights) -> Float[Array, ""]:
    """sum_name lambda_name · term_name over the terms present."""
    total = jnp.zeros((), jnp.float32)
    for name, value in terms.items():
        total = total + jnp.asarray(getattr(weights, name), jnp.float32) * value
    return total
