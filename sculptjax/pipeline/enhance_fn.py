"""The compiled enhancement programs: ``enhance_latents`` over a grid of traced knobs, sharded.

``make_enhance_fn`` builds it once for the loaded modules, the schedules and the settings that fix
the program (every EnhanceConfig field but the traced knobs and those that only shape prompts,
background or key); the caller keeps it and passes it to ``enhance_photo`` / ``enhance_photo_grid``,
so another image, seed or knob value reuses the compilation.

Two programs, so that a device holds only the networks of the running one: ``run`` (the base UNet
and the ControlNet: inversion and PnP sampling down to the refiner's handoff) and ``refine`` (the
refiner UNet alone: the Euler steps after the handoff). ``run_enhance_fn`` runs them one after the
other and drops its device copies of the base parameters before the refiner's are placed; weights
the caller keeps in host memory (``enhance_models.load_enhance_weights``) are then on the device
only while their program runs.

Sharding (``sculptjax.sharding``): the knob axis K of the grid is split across the mesh's devices
(``shard_map``: each device vmaps its K / D settings), every parameter, latent, image and
conditioning is replicated. K must be a multiple of D; ``run_enhance_fn`` pads and drops.
The inversion does not depend on the knobs, so under vmap it runs once per device, not per setting.
Replicated parameters cost each device one copy (float32: SDXL base 9.6 GiB, depth ControlNet
4.7 GiB, refiner 8.5 GiB); splitting the grid only divides the activations. A fully-sharded
parameter layout (weights split along their own axes, gathered layer by layer) would be needed
only where one copy and one setting's activations do not fit a device; it is not implemented.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple, Optional

import jax
from jax.sharding import Mesh, PartitionSpec

from sculptjax.diffusion.enhance import (EnhanceConfig, EnhanceModels, enhance_base_latents, enhance_refine_latents,
                                         refiner_runs, sdxl_control_fn, sdxl_unet_fn)
from sculptjax.diffusion.schedules import ScheduleConfig
from sculptjax.errors import ConfigError
from sculptjax.models.pipeline import Component, unet_eps_fn
from sculptjax.sharding import (DATA_AXIS, DeviceSpec, batch_sharding, make_mesh, pad_batch, padded_size,
                                replicate, replicated, shard_batch, unpad_batch)

__all__ = ["TRACED_KNOBS", "EnhanceFn", "make_enhance_fn", "run_enhance_fn", "program_settings"]

TRACED_KNOBS = ("tau_f", "tau_A", "guidance_scale", "controlnet_scale")
"""EnhanceConfig fields that are traced: a grid over them runs as one compiled, vmapped call."""

# EnhanceConfig fields that only shape the prompts, the background or the key, never the program
_OUTSIDE_PROGRAM = ("class_name", "rare_token", "negative_prompt", "azimuth", "view_suffix", "inpaint_method", "seed")


class EnhanceFn(NamedTuple):
    """The compiled enhancement programs and what they were built for.

    ``run(unet_params, control_params, z0, bg_latent, control_image, mask, conds, key, grid) ->
    latents (K, h, w, C)``: a ``jax.jit`` function (the base part; the handoff latents when
    ``refine`` is set, else the final ones); ``grid`` maps each of ``TRACED_KNOBS`` to (K,) float32
    values, K a multiple of the mesh's device count. ``refine(refiner_params, latents, bg_latent,
    mask, conds, key) -> latents (K, h, w, C)``: the refiner's program, or None when the refiner
    does not run. ``settings``: the ``program_settings`` of the config it was built for; ``mesh``:
    the device mesh they run on.
    """

    run: Callable
    settings: dict
    mesh: Mesh
    refine: Optional[Callable] = None


def program_settings(cfg: EnhanceConfig) -> dict:
    """The EnhanceConfig fields that fix the compiled program (not traced, not prompt-only)."""
    return {k: v for k, v in dataclasses.asdict(cfg).items() if k not in TRACED_KNOBS + _OUTSIDE_PROGRAM}


def make_enhance_fn(base, cfg: EnhanceConfig, *, controlnet=None, refiner=None,
                    devices: DeviceSpec = None, compiler_options: dict | None = None) -> EnhanceFn:
    """Build the jitted, knob-vmapped, knob-sharded base and refiner programs for these models.

    base: the SDXL ``Pipeline``; controlnet / refiner: a ControlNet ``Component`` and the refiner
    ``Pipeline``, or None. devices: see ``sculptjax.sharding.make_mesh`` (default every local device).
    compiler_options: XLA compiler options of both programs (``jax.jit``'s; default XLA's own).
    Parameters are arguments of the programs, not constants, so a LoRA-merged tree reuses them;
    only the modules and the scheduler configs are read here.
    """
    sched = ScheduleConfig.from_dict(base.scheduler_config or {}, source=f"{base.folder}/scheduler")
    r_sched = None
    if refiner is not None:
        r_sched = ScheduleConfig.from_dict(refiner.scheduler_config or {}, source=f"{refiner.folder}/scheduler")
    unet_module = base.unet.module
    control_module = None if controlnet is None else controlnet.module
    refiner_module = None if refiner is None else refiner.unet.module
    sites = unet_module.site_names()
    mesh = make_mesh(devices)
    with_refiner = refiner_runs(cfg, sched, refiner is not None)

    def base_local(up, cp, z0, bg, img, m, conds, key, grid):
        models = EnhanceModels(
            sdxl_unet_fn(Component(unet_module, up)),
            None if control_module is None else sdxl_control_fn(Component(control_module, cp)), sites, sched)

        def one(knobs):  # the traced knobs of one setting
            return enhance_base_latents(models, conds, cfg, z0, img, m, bg, key, refiner_follows=refiner is not None,
                                        **knobs).latent

        return jax.vmap(one)(grid)

    def refine_local(rp, zs, bg, m, conds, key):
        models = EnhanceModels(None, None, sites, sched, unet_eps_fn(Component(refiner_module, rp)), r_sched)
        return jax.vmap(lambda z: enhance_refine_latents(models, conds, cfg, z, m, bg, key))(zs)

    whole, split = PartitionSpec(), PartitionSpec(DATA_AXIS)
    rep, bat = replicated(mesh), batch_sharding(mesh)
    sharded = jax.shard_map(base_local, mesh=mesh, in_specs=(whole,) * 8 + (split,), out_specs=split, check_vma=False)
    run = jax.jit(sharded, in_shardings=(rep,) * 8 + (bat,), out_shardings=bat,
                  compiler_options=compiler_options)
    refine = None
    if with_refiner:
        r_sharded = jax.shard_map(refine_local, mesh=mesh, in_specs=(whole, split) + (whole,) * 4, out_specs=split,
                                  check_vma=False)
        refine = jax.jit(r_sharded, in_shardings=(rep, bat) + (rep,) * 4, out_shardings=bat,
                         compiler_options=compiler_options)
    return EnhanceFn(run, program_settings(cfg), mesh, refine)


def run_enhance_fn(fn: EnhanceFn, cfg: EnhanceConfig, params: tuple, inputs: tuple, grid: dict,
                   on_program: Optional[Callable[[str], None]] = None) -> Any:
    """``fn.run`` then ``fn.refine`` on a grid of any size K: pads K to the device count, places the
    arguments on the mesh, drops the padding. params: (unet, controlnet, refiner) trees, None where
    absent, or zero-argument functions returning them (called as their program starts, so a tree
    made for one program, e.g. a LoRA-merged UNet, does not outlive it); inputs: (z0, bg_latent,
    control_image, mask, conds, key). ``on_program('base' | 'refiner')`` is called as each program
    starts. Returns latents (K, h, w, C)."""
    if program_settings(cfg) != fn.settings:
        diff = sorted(k for k, v in program_settings(cfg).items() if fn.settings.get(k) != v)
        raise ConfigError(f"enhance: the EnhanceFn was made for other settings ({', '.join(diff)} differ); "
                          "build one for this config with make_enhance_fn(base, cfg, ...)")
    k = len(next(iter(grid.values())))
    n = padded_size(k, fn.mesh)
    z0, bg, img, m, conds, key = inputs
    tree = lambda p: p() if callable(p) else p  # noqa: E731
    placed = replicate((tree(params[0]), tree(params[1]), z0, bg, img, m, conds, key), fn.mesh)
    if on_program is not None:
        on_program("base")
    zs = fn.run(*placed, shard_batch(pad_batch(grid, n), fn.mesh))
    del placed  # the base networks' device copies go before the refiner's arrive
    if fn.refine is not None:
        placed = replicate((tree(params[2]), bg, m, conds, key), fn.mesh)
        if on_program is not None:
            on_program("refiner")
        zs = fn.refine(placed[0], zs, *placed[1:])
    return unpad_batch(zs, k)
