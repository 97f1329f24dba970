"""D-RMSE (Image Sculpting, Sec. 5): depth disagreement between the coarse render and the result.

D-RMSE = sqrt(mean_pixels((D(coarse) - D(enhanced))^2)), D = MiDaS (a Flax DPT: DPT-Hybrid
``Intel/dpt-hybrid-midas`` by default, DPT-Large ``Intel/dpt-large`` as an option) at the model's
input size (384 x 384). The paper does not say how the depths are scaled; ``scaling`` chooses:

* 'raw' (default): the MiDaS output as is (relative inverse depth, arbitrary scale);
* 'normalized': each map min-max normalised to [0, 1] on its own;
* 'max255': each map times 255 / its max (the depth image of transformers' depth pipeline);
* 'aligned': the enhanced map scale-and-shift aligned to the coarse one by least squares,
  argmin_{s,t} |s D_e + t - D_c|^2 (Ranftl et al. 2020, eq. 4) - not symmetric in its arguments.
"""

from __future__ import annotations

from functools import partial
from typing import Union

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from sculptjax.errors import ConfigError
from sculptjax.metrics.handles import depth_batch, resolve
from sculptjax.metrics.pairs import pair_lists, prepare

__all__ = ["d_rmse", "depth_rmse", "SCALINGS"]

SCALINGS = ("raw", "normalized", "max255", "aligned")


def _minmax(d):
    lo = jnp.min(d, axis=(-2, -1), keepdims=True)
    hi = jnp.max(d, axis=(-2, -1), keepdims=True)
    return (d - lo) / jnp.where(hi > lo, hi - lo, 1.0)


def _max255(d):
    hi = jnp.max(d, axis=(-2, -1), keepdims=True)
    return d * (255.0 / jnp.where(hi > 0, hi, 1.0))


def _align(de, dc):
    """Least-squares s, t with s * de + t ~ dc per map; constant de gives s = 0, t = mean(dc)."""
    me, mc = jnp.mean(de, axis=(-2, -1), keepdims=True), jnp.mean(dc, axis=(-2, -1), keepdims=True)
    ve = jnp.mean(jnp.square(de - me), axis=(-2, -1), keepdims=True)
    cov = jnp.mean((de - me) * (dc - mc), axis=(-2, -1), keepdims=True)
    s = jnp.where(ve > 0, cov / jnp.where(ve > 0, ve, 1.0), 0.0)
    return s * (de - me) + mc


@partial(jax.jit, static_argnames=("scaling",))
def depth_rmse(d_coarse: Float[Array, "*B H W"], d_enhanced: Float[Array, "*B H W"],
               scaling: str = "raw") -> Float[Array, "*B"]:
    """D-RMSE of depth maps already estimated (differentiable; ``scaling`` as the module doc)."""
    if scaling == "raw":
        dc, de = d_coarse, d_enhanced
    elif scaling == "normalized":
        dc, de = _minmax(d_coarse), _minmax(d_enhanced)
    elif scaling == "max255":
        dc, de = _max255(d_coarse), _max255(d_enhanced)
    elif scaling == "aligned":
        dc, de = d_coarse, _align(d_enhanced, d_coarse)
    else:
        raise ConfigError(f"depth scaling {scaling!r} is not one of {', '.join(SCALINGS)}")
    return jnp.sqrt(jnp.mean(jnp.square(dc - de), axis=(-2, -1)))


def d_rmse(coarse, enhanced, model=None, *, scaling: str = "raw", background: str = "white",
           batch_size: int = 8, return_depths: bool = False):
    """D-RMSE of (coarse rendering, enhanced image) pairs.

    coarse, enhanced: one image each (array or path) or equally long batches / lists.
    model: a ``load_midas`` pair, a DPT folder / repo id, or None for ``Intel/dpt-hybrid-midas``
      in the local Hugging Face cache.
    Returns a float for one pair, else a (B,) float64 array (>= 0; 0 for identical images);
    with ``return_depths`` also the two (B, S, S) depth stacks.
    """
    if scaling not in SCALINGS:
        raise ConfigError(f"depth scaling {scaling!r} is not one of {', '.join(SCALINGS)}")
    lc, le, single = pair_lists(coarse, enhanced, ("coarse", "enhanced"))
    m = resolve(model, "midas", background)
    # Each side in its own batches: swapping the arguments swaps the depth stacks bit for bit, so
    # D-RMSE is symmetric by construction (a shared batch would put each image at another position).
    dc = depth_batch(m, prepare(lc, m.spec), batch_size)
    de = depth_batch(m, prepare(le, m.spec), batch_size)
    r = np.asarray(depth_rmse(jnp.asarray(dc), jnp.asarray(de), scaling), np.float64)
    out: Union[float, np.ndarray] = float(r[0]) if single else r
    return (out, dc, de) if return_depths else out
