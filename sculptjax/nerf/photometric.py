"""Photometric multi-view reconstruction (no guidance): fit the field to posed RGBA views.

Used to validate the field and the renderer on known scenes (the demo asset rendered from N
views). Each step draws ``rays_per_step`` random pixels of all training views and minimises

    L = mean |C(r) - (M I + (1 - M) bg)|^2 + lambda_mask · mean |O(r) - M|^2

with Adam and an exponentially decaying learning rate. Steps run in jit-compiled ``lax.scan``
blocks of ``scan_chunk`` steps; between blocks the occupancy grid is refreshed (Instant-NGP), so
samples concentrate in occupied space. Step s uses the key ``fold_in(key, s)``: deterministic.
On several devices (``devices``, ``sculptjax.sharding``) each step's rays are split across them,
the field and Adam state replicated.
"""

from __future__ import annotations

import time
from typing import Dict, List, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float

from sculptjax.core.camera import Camera
from sculptjax.errors import InputError
from sculptjax.nerf.config import PhotometricConfig
from sculptjax.nerf.field import field_apply
from sculptjax.nerf.losses import mask_loss, rgb_loss
from sculptjax.nerf.sampling import OccupancyGrid, occupancy_grid_init, occupancy_grid_update
from sculptjax.nerf.train import (TrainState, check_finite, init_train_state, make_optimizer,
                                  optimizer_update, progress_bar)
from sculptjax.nerf.volume_render import camera_rays, render_image, render_rays
from sculptjax.sharding import DeviceSpec, constrain_batch, make_mesh, replicate

__all__ = ["check_views", "train_photometric", "render_eval", "psnr"]


def check_views(images, masks, cameras: Sequence[Camera], radius: float):
    """Validate a multi-view set before training; returns float32 numpy arrays (N,H,W,3), (N,H,W)."""
    images = np.asarray(images, np.float32)
    if images.ndim != 4 or images.shape[-1] != 3:
        raise InputError(f"images must be (N, H, W, 3) RGB, got {images.shape}; drop the alpha "
                         "channel into `masks`")
    if masks is None:
        raise InputError("photometric reconstruction needs an object mask per view: give RGBA images "
                         "(alpha = mask) or a mask array (N, H, W) in [0, 1]")
    masks = np.asarray(masks, np.float32)
    if masks.shape != images.shape[:3]:
        raise InputError(f"masks must be (N, H, W) = {images.shape[:3]}, got {masks.shape}")
    if len(cameras) != images.shape[0]:
        raise InputError(f"got {images.shape[0]} images but {len(cameras)} cameras")
    for i, m in enumerate(masks):
        if m.max() <= 0.0:
            raise InputError(f"the mask of view {i} is empty; every training view must see the object")
    for i, c in enumerate(cameras):
        if (c.height, c.width) != images.shape[1:3]:
            raise InputError(f"camera {i} is {c.width}x{c.height} but the images are "
                             f"{images.shape[2]}x{images.shape[1]}")
        pos = np.asarray(c.position)
        if np.all(np.abs(pos) <= radius):
            raise InputError(f"camera {i} at {pos.round(3).tolist()} is inside the scene bound "
                             f"[-{radius}, {radius}]^3; move it out or lower field.radius")
    return images, masks


def psnr(a, b) -> float:
    """Peak signal-to-noise ratio in dB of two images in [0, 1]."""
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return float("inf") if mse == 0 else -10.0 * np.log10(mse)


def _make_block(cfg: PhotometricConfig, optimizer, n_steps: int, mesh=None):
    fcfg = cfg.field.field_config()
    rcfg = cfg.render_config(True)
    bg = jnp.asarray(cfg.background, jnp.float32)
    b = cfg.rays_per_step

    def loss_fn(params, o, d, rgb, m, key, grid):
        o, d, rgb, m = constrain_batch((o, d, rgb, m), mesh)
        out = render_rays(params, fcfg, rcfg, o, d, key, bg, grid)
        terms = {"rgb": rgb_loss(out["rgb"], rgb, m, bg), "mask": mask_loss(out["opacity"], m)}
        return terms["rgb"] + jnp.float32(cfg.mask_weight) * terms["mask"], terms

    def one(state: TrainState, data, grid):
        key = jax.random.fold_in(state.key, state.step)
        k_pick, k_render = jax.random.split(key)
        idx = jax.random.randint(k_pick, (b,), 0, data["origins"].shape[0])
        (total, terms), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            state.params, data["origins"][idx], data["dirs"][idx], data["rgb"][idx], data["mask"][idx],
            k_render, grid)
        updates, opt_state = optimizer_update(optimizer, grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        return TrainState(params, opt_state, state.step + 1, state.key), dict(terms, total=total)

    @jax.jit
    def block(state, data, grid):
        return jax.lax.scan(lambda s, _: one(s, data, grid), state, None, length=n_steps)

    return block


def train_photometric(cfg: PhotometricConfig, images, masks, cameras: Sequence[Camera], *,
                      progress: bool = True, state: Optional[TrainState] = None, devices: DeviceSpec = None):
    """Fit a field to posed views. Returns (TrainState, OccupancyGrid or None, history).

    images (N, H, W, 3) in [0, 1], masks (N, H, W) in [0, 1], cameras: N Cameras.
    history: a list of {'step', 'rgb', 'mask', 'total', 'seconds'} (means over each block).
    devices: the devices the rays are split across (``sculptjax.sharding.make_mesh``; default all local).
    """
    cfg.validate()
    fcfg = cfg.field.field_config()
    images, masks = check_views(images, masks, cameras, fcfg.radius)
    rays = [camera_rays(c) for c in cameras]
    data = {"origins": jnp.concatenate([r[0] for r in rays]), "dirs": jnp.concatenate([r[1] for r in rays]),
            "rgb": jnp.asarray(images.reshape(-1, 3)), "mask": jnp.asarray(masks.reshape(-1))}
    sched = optax.exponential_decay(cfg.optim.lr, cfg.steps, cfg.lr_end_factor)
    opt = make_optimizer(cfg.optim.lr, cfg.optim.beta1, cfg.optim.beta2, cfg.optim.eps, schedule=sched)
    if state is None:
        state = init_train_state(jax.random.PRNGKey(cfg.seed), fcfg, opt)
    grid = occupancy_grid_init(cfg.occupancy_resolution) if cfg.occupancy_resolution > 0 else None
    mesh = make_mesh(devices)
    state, data, grid = replicate((state, data, grid), mesh)
    density_fn = lambda p, x: field_apply(p, x, fcfg)[0]
    upd = jax.jit(lambda g, k, p: occupancy_grid_update(g, k, lambda x: density_fn(p, x), fcfg.radius,
                                                        threshold=cfg.occupancy_threshold))
    blocks = {}
    history: List[Dict[str, float]] = []
    bar = progress_bar() if progress else None
    task = bar.add_task("photometric", total=cfg.steps, completed=int(state.step), losses="") if bar else None
    t0 = time.perf_counter()
    if bar:
        bar.start()
    try:
        while int(state.step) < cfg.steps:
            s = int(state.step)
            n = min(cfg.scan_chunk, cfg.steps - s)
            if n not in blocks:
                blocks[n] = _make_block(cfg, opt, n, mesh)
            state, terms = blocks[n](state, data, grid)
            means = {k: float(jnp.mean(v)) for k, v in terms.items()}
            finite = np.all([np.isfinite(np.asarray(v)) for v in terms.values()], axis=0)
            if not finite.all():
                i = int(np.argmin(finite))
                check_finite(s + i, {k: v[i] for k, v in terms.items()})
            if grid is not None and (s + n) % cfg.occupancy_every == 0:
                grid = upd(grid, jax.random.fold_in(state.key, 10_000_000 + s), state.params)
            history.append(dict(means, step=s + n, seconds=time.perf_counter() - t0))
            if bar:
                bar.update(task, advance=n, losses=" ".join(f"{k}={v:.4g}" for k, v in means.items()))
    finally:
        if bar:
            bar.stop()
    return state, grid, history


def render_eval(params, cfg: PhotometricConfig, cameras: Sequence[Camera], grid: Optional[OccupancyGrid] = None,
                key=None) -> Dict[str, Float[Array, "N ..."]]:
    """Render cameras deterministically (no jitter): rgb (N, H, W, 3), opacity (N, H, W), depth."""
    fcfg = cfg.field.field_config()
    rcfg = cfg.render_config(False)
    bg = jnp.asarray(cfg.background, jnp.float32)
    key = jax.random.PRNGKey(0) if key is None else key
    fn = jax.jit(lambda p, c, g: render_image(p, fcfg, rcfg, c, key, bg, g))
    outs = [fn(params, c, grid) for c in cameras]
    return {k: jnp.stack([o[k] for o in outs]) for k in outs[0]}
