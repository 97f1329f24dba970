"""Tiled VAE decoding (diffusers' ``AutoencoderKL.tiled_decode``): large latents decoded tile by
tile, overlaps cross-faded, so memory is bounded by one tile's decoder activations."""

from __future__ import annotations

import functools
from typing import Optional

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.errors import InputError
from sculptjax.models.vae import AutoencoderKL, vae_decode

__all__ = ["vae_tiled_decode"]


def _decode_apply(module: AutoencoderKL, params, z):
    return module.apply({"params": params}, z, method=AutoencoderKL.decode)


# jit keyed on the (hashable, frozen) module: repeated tiled decodes reuse each tile shape's program
_decode_jit = jax.jit(_decode_apply, static_argnums=0)


def _blend(a: jax.Array, b: jax.Array, extent: int, axis: int) -> jax.Array:
    """diffusers' blend_v / blend_h: the first ``extent`` rows/cols of b fade in from a's last ones."""
    e = min(a.shape[axis], b.shape[axis], extent)
    if e <= 0:
        return b
    w = (jnp.arange(e, dtype=jnp.float32) / e).astype(b.dtype)
    shape = [1] * b.ndim
    shape[axis] = e
    w = w.reshape(shape)
    a_tail = jax.lax.slice_in_dim(a, a.shape[axis] - e, a.shape[axis], axis=axis)
    b_head = jax.lax.slice_in_dim(b, 0, e, axis=axis)
    mixed = a_tail * (1 - w) + b_head * w
    return jax.lax.concatenate([mixed, jax.lax.slice_in_dim(b, e, b.shape[axis], axis=axis)], axis)


def vae_tiled_decode(module: AutoencoderKL, params, z: Float[Array, "B h w c"], *,
                     tile_latent_size: Optional[int] = None, tile_sample_size: Optional[int] = None,
                     overlap: float = 0.25) -> Float[Array, "B H W Co"]:
    """Decode large latents tile by tile with linear blending of overlaps (diffusers' ``tiled_decode``).

    Tiles are ``tile_latent_size`` latent pixels (default sample_size / f) with stride
    int(tile_latent_size·(1-overlap)); neighbouring decoded tiles are cross-faded over
    int(tile_sample_size·overlap) pixels, in diffusers' order (so the result equals diffusers
    ``vae.enable_tiling(); vae.decode(z)``). Memory is bounded by one tile's decoder activations.
    """
    cfg = module.cfg
    f = cfg.downscale
    tl = int(tile_latent_size if tile_latent_size is not None else cfg.sample_size / f)
    ts = int(tile_sample_size if tile_sample_size is not None else cfg.sample_size)
    if tl < 1 or ts < 1 or not 0 <= overlap < 1:
        raise InputError(f"vae_tiled_decode: bad tiling (latent tile {tl}, sample tile {ts}, overlap {overlap})")
    if z.shape[1] <= tl and z.shape[2] <= tl:
        return vae_decode(module, params, z)
    stride = max(int(tl * (1 - overlap)), 1)
    extent = int(ts * overlap)
    limit = ts - extent
    rows = [[_decode_jit(module, params, z[:, i:i + tl, j:j + tl]) for j in range(0, z.shape[2], stride)]
            for i in range(0, z.shape[1], stride)]
    return _assemble(rows, extent, limit)


@functools.partial(jax.jit, static_argnums=(1, 2))
def _assemble(rows, extent: int, limit: int):
    """Cross-fade the decoded tiles (rows of columns) and crop them into one image: one compiled
    program for all the blends, which op by op would each compile several tiny ones."""
    rows = [list(row) for row in rows]
    out_rows = []
    for i, row in enumerate(rows):
        pieces = []
        for j in range(len(row)):
            tile = row[j]
            if i > 0:
                tile = _blend(rows[i - 1][j], tile, extent, axis=1)
            if j > 0:
                tile = _blend(row[j - 1], tile, extent, axis=2)
            row[j] = tile  # diffusers blends in place: later neighbours see the blended tile
            pieces.append(tile[:, :limit, :limit])
        out_rows.append(jnp.concatenate(pieces, axis=2))
    return jnp.concatenate(out_rows, axis=1)
