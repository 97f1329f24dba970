"""Training of the guided single-view reconstruction (threestudio's Zero123 system, "accumulate").

Every step renders (a) the reference view and (b) a batch of random views, and minimises

    L = l_rgb·rgb + l_mask·mask + l_sds·SDS(random views) + l_ns·(2D normal smoothness)
      + l_ns3·(3D normal smoothness) + l_or·orientation + l_sp·sparsity(random) + l_op·opaque

(see ``sculptjax.nerf.losses`` and ``sculptjax.nerf.sds``) with Adam. The render resolutions and
the random-view batch size follow a schedule of phases switching at fixed steps; each phase is one
jit-compiled step (shapes are static per phase; loss weights, the step and keys are traced).

State (``TrainState``): params, Adam state, step, PRNG key. The key of step s is
``fold_in(state.key, s)``, so a run resumed from an orbax checkpoint continues bit-identically.
A NaN guard stops the run with a NumericalError naming the step and the loss terms that went bad.
On several devices (``devices``, ``sculptjax.sharding``) the rays of every rendered chunk are split
across them; parameters, optimizer state, the reference and the prior are replicated.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Callable, Dict, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jaxtyping import Array, Float

from sculptjax.core.camera import Camera, sample_spherical_cameras
from sculptjax.errors import InputError, NumericalError
from sculptjax.nerf.config import ReconstructConfig
from sculptjax.nerf.field import FieldConfig, init_field
from sculptjax.nerf.losses import (LossWeights, mask_loss, normal_smooth_2d_loss, normal_smooth_3d_loss,
                                   opaque_loss, orientation_loss, rgb_loss, sparsity_loss, weighted_total)
from sculptjax.nerf.sds import ViewBatch
from sculptjax.nerf.volume_render import camera_rays, render_ray_sets
from sculptjax.sharding import DeviceSpec, make_mesh, replicate, replicated

__all__ = ["TrainState", "make_optimizer", "optimizer_update", "init_train_state", "save_checkpoint", "restore_checkpoint",
           "latest_checkpoint", "check_finite", "Phase", "phases", "phase_at", "make_guided_step",
           "prepare_reference", "train_guided", "progress_bar"]


@struct.dataclass
class TrainState:
    """params (field pytree), opt_state (optax Adam), step () int32, key (2,) uint32."""

    params: dict
    opt_state: tuple
    step: Array
    key: Array


def make_optimizer(lr, beta1: float = 0.9, beta2: float = 0.99, eps: float = 1e-15,
                   schedule: Optional[Callable] = None) -> optax.GradientTransformation:
    """Adam (threestudio's zero123 optimiser: lr 0.01, betas (0.9, 0.99))."""
    return optax.adam(schedule if schedule is not None else lr, b1=beta1, b2=beta2, eps=eps)


def optimizer_update(optimizer, grads, opt_state, params):
    """``optimizer.update`` under standard dtype promotion (optax mixes Python floats and int32
    step counts, which strict promotion rejects)."""
    with jax.numpy_dtype_promotion("standard"):
        return optimizer.update(grads, opt_state, params)


def init_train_state(key, fcfg: FieldConfig, optimizer) -> TrainState:
    k_init, k_run = jax.random.split(key)
    params = init_field(k_init, fcfg)
    return TrainState(params, optimizer.init(params), jnp.zeros((), jnp.int32), k_run)


# ------------------------------------------------------------------ checkpoints
def save_checkpoint(directory, state, name: Optional[str] = None) -> Path:
    """Write ``state`` (any pytree) to ``directory/step_XXXXXXX`` with orbax; returns that path."""
    import orbax.checkpoint as ocp

    step = int(np.asarray(state.step)) if hasattr(state, "step") else 0
    path = Path(directory).absolute() / (name or f"step_{step:07d}")
    if path.exists():
        import shutil

        shutil.rmtree(path)
    ckpt = ocp.StandardCheckpointer()
    ckpt.save(path, state)
    ckpt.wait_until_finished()
    ckpt.close()
    return path


def restore_checkpoint(path, template):
    """Read a checkpoint written by ``save_checkpoint`` into the structure of ``template``."""
    import orbax.checkpoint as ocp

    path = Path(path).absolute()
    if not path.is_dir():
        raise InputError(f"checkpoint {path} does not exist")
    abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, template)
    ckpt = ocp.StandardCheckpointer()
    try:
        out = ckpt.restore(path, abstract)
    except Exception as e:  # orbax raises several types for structure mismatches
        raise InputError(f"checkpoint {path} does not match this config: {str(e).splitlines()[0]}") from None
    finally:
        ckpt.close()
    return out


def latest_checkpoint(directory) -> Optional[Path]:
    d = Path(directory)
    cands = sorted(p for p in d.glob("step_*") if p.is_dir()) if d.is_dir() else []
    return cands[-1] if cands else None


def check_finite(step: int, losses: Dict[str, Array]) -> None:
    """Raise NumericalError naming the step and every loss term that is NaN or inf."""
    bad = {k: float(v) for k, v in losses.items() if not np.isfinite(np.asarray(v)).all()}
    if bad:
        terms = ", ".join(f"{k}={v}" for k, v in sorted(bad.items()))
        raise NumericalError(f"training diverged at step {step}: non-finite loss terms {terms}; "
                             "lower optim.lr or the loss weights, or check the input image")


def progress_bar():
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeRemainingColumn(), TextColumn("{task.fields[losses]}"), transient=False)


# ------------------------------------------------------------------ schedule
@dataclasses.dataclass(frozen=True)
class Phase:
    start: int
    ref_resolution: int
    rand_resolution: int
    batch: int


def phases(cfg: ReconstructConfig) -> Sequence[Phase]:
    """The piecewise-constant resolution/batch schedule as phases starting at merged milestones."""
    r, v = cfg.reference, cfg.random_views
    starts = sorted({0, *r.milestones, *v.milestones})
    out = []
    for s in starts:
        ri = sum(s >= m for m in r.milestones)
        vi = sum(s >= m for m in v.milestones)
        out.append(Phase(s, r.resolutions[ri], v.resolutions[vi], v.batch_sizes[vi]))
    return tuple(out)


def phase_at(step: int, ph: Sequence[Phase]) -> Phase:
    return [p for p in ph if p.start <= step][-1]


# ------------------------------------------------------------------ the step
def make_guided_step(cfg: ReconstructConfig, phase: Phase, optimizer, devices: DeviceSpec = None) -> Callable:
    """``step(state, ref, guidance, weights) -> (state, losses)`` for one phase, jit-compiled (one
    program for any state: the state is placed replicated on the devices before each call).

    devices: the devices the rays are split across (``sculptjax.sharding.make_mesh``; default all
    local); every argument and output is replicated over them.

    ref: dict with 'rgb' (H, W, 3), 'mask' (H, W) at the phase's reference resolution and
    'camera' (Camera); guidance: the prior (a pytree callable, see ``train_guided``);
    weights: LossWeights of float32 arrays.
    """
    fcfg = cfg.field.field_config()
    rcfg = cfg.render_config(True)
    bg = jnp.asarray(cfg.background, jnp.float32)
    v = cfg.random_views
    mesh = make_mesh(devices)

    def loss_fn(params, ref, guidance, weights, key, step):
        k_ref, k_cam, k_rand, k_g = jax.random.split(key, 4)
        cams, (ele, azi, dist) = sample_spherical_cameras(
            k_cam, phase.batch, elevation_range=tuple(v.elevation_range), azimuth_range=tuple(v.azimuth_range),
            distance_range=tuple(v.distance_range), fovy_range=tuple(v.fovy_range), width=phase.rand_resolution)
        # (a) the reference view and (b) the random views: one chunked, rematerialised render
        o, d = camera_rays(ref["camera"])
        ro_o, ro_d = jax.vmap(camera_rays)(cams)                 # (B, r·r, 3) each
        sets = [(o, d, k_ref), (ro_o.reshape(-1, 3), ro_d.reshape(-1, 3), k_rand)]
        out, ro = render_ray_sets(params, fcfg, rcfg, sets, bg, mesh=mesh)
        ro = {k: x.reshape(ro_o.shape[:2] + x.shape[1:]) for k, x in ro.items()}
        ro["dirs"] = ro_d
        h = ref["camera"].height
        terms = {
            "rgb": rgb_loss(out["rgb"], ref["rgb"].reshape(-1, 3), ref["mask"].reshape(-1), bg),
            "mask": mask_loss(out["opacity"], ref["mask"].reshape(-1)),
            "normal_smooth": normal_smooth_2d_loss(out["normal"].reshape(1, h, -1, 3)),
            "normal_smooth_3d": normal_smooth_3d_loss(out["normal_perturb_delta"]),
            "orientation": orientation_loss(out["weights"], out["sample_normals"], d, out["opacity"]),
            "opaque": opaque_loss(out["opacity"]),
        }
        # (b) scored by the prior
        r = phase.rand_resolution
        images = ro["rgb"].reshape(phase.batch, r, r, 3)
        terms["sds"] = guidance(images, ViewBatch(ele, azi, dist), k_g, step)
        terms["normal_smooth"] = terms["normal_smooth"] + normal_smooth_2d_loss(ro["normal"].reshape(phase.batch, r, r, 3))
        terms["normal_smooth_3d"] = terms["normal_smooth_3d"] + normal_smooth_3d_loss(ro["normal_perturb_delta"])
        terms["orientation"] = terms["orientation"] + orientation_loss(
            ro["weights"].reshape(-1, ro["weights"].shape[-1]), ro["sample_normals"].reshape(-1, ro["weights"].shape[-1], 3),
            ro["dirs"].reshape(-1, 3), ro["opacity"].reshape(-1))
        terms["sparsity"] = sparsity_loss(ro["opacity"])
        terms["opaque"] = terms["opaque"] + opaque_loss(ro["opacity"])
        total = weighted_total(terms, weights)
        return total, terms

    @functools.partial(jax.jit, in_shardings=replicated(mesh), out_shardings=replicated(mesh))
    def placed_step(state: TrainState, ref, guidance, weights):
        key = jax.random.fold_in(state.key, state.step)
        (total, terms), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            state.params, ref, guidance, weights, key, state.step)
        updates, opt_state = optimizer_update(optimizer, grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        terms = dict(terms, total=total)
        return TrainState(params, opt_state, state.step + 1, state.key), terms

    def step(state: TrainState, ref, guidance, weights):
        # jit keys its cache on the input shardings: a fresh (unplaced) state and the replicated one
        # a step returns would otherwise compile the step twice (the same for the other arguments)
        return placed_step(*replicate((state, ref, guidance, weights), mesh))

    return step


class GuidedStepCache:
    """Compiled guided-training steps kept by the caller across ``train_guided`` calls.

    One step per phase, config and device set: the key is every ReconstructConfig field but
    ``seed``, ``steps`` and ``checkpoint_every`` (which never enter the step), the phase and the
    devices. A second run with another image, seed, step count or a prior of the same pytree
    structure reuses the compiled step instead of compiling its own.
    """

    def __init__(self):
        self._steps: Dict[tuple, Callable] = {}

    def __len__(self) -> int:
        """The number of compiled steps held."""
        return len(self._steps)

    def step(self, cfg: ReconstructConfig, phase: Phase, optimizer, devices: DeviceSpec = None) -> Callable:
        """``make_guided_step(cfg, phase, optimizer, devices)``, built on the first call for its key;
        ``optimizer`` must be ``cfg``'s (``make_optimizer`` of ``cfg.optim``)."""
        mesh = make_mesh(devices)
        settings = dataclasses.replace(cfg, seed=0, steps=0, checkpoint_every=0)
        key = (repr(settings), phase, tuple(d.id for d in mesh.devices.flat))
        if key not in self._steps:
            self._steps[key] = make_guided_step(cfg, phase, optimizer, mesh)
        return self._steps[key]


def prepare_reference(image: Float[Array, "H W 3"], mask: Float[Array, "H W"], cfg: ReconstructConfig,
                      resolution: int) -> dict:
    """The reference image and mask resized (area-averaging) to ``resolution``, and its camera."""
    r = cfg.reference
    img = jax.image.resize(jnp.asarray(image, jnp.float32), (resolution, resolution, 3), "linear", antialias=True)
    m = jax.image.resize(jnp.asarray(mask, jnp.float32), (resolution, resolution), "linear", antialias=True)
    cam = Camera.from_spherical(r.elevation, r.azimuth, r.distance, r.fovy, width=resolution)
    return {"rgb": jnp.clip(img, 0.0, 1.0), "mask": jnp.clip(m, 0.0, 1.0), "camera": cam}


def _as_pytree_callable(guidance):
    """Plain functions become a static ``Partial`` (their closed-over arrays are jit constants);
    pytree callables (flax.struct dataclasses, Partial) pass through as traced arguments."""
    leaves = jax.tree_util.tree_leaves(guidance)
    if len(leaves) == 1 and leaves[0] is guidance:
        if not callable(guidance):
            raise InputError(f"guidance must be callable, got {type(guidance).__name__}")
        return jax.tree_util.Partial(guidance)
    return guidance


def train_guided(cfg: ReconstructConfig, image, mask, guidance, *, out_dir=None, resume: bool = False,
                 steps: Optional[int] = None, progress: bool = True, callback=None, devices: DeviceSpec = None,
                 step_cache: Optional[GuidedStepCache] = None):
    """Run the guided reconstruction; returns (final TrainState, list of per-step loss dicts).

    ``guidance(images, views, key, step) -> loss`` (protocol of ``sculptjax.nerf.sds``); pass a
    pytree callable (e.g. ``Zero123Guidance``) so that its weights are jit arguments, or any plain
    function. With ``out_dir``, orbax checkpoints go to ``out_dir/checkpoints`` every
    ``cfg.checkpoint_every`` steps and at the end; ``resume=True`` continues from the latest one.
    ``devices``: see ``make_guided_step``. ``step_cache``: a ``GuidedStepCache`` the caller keeps, so
    that the next run of the same settings reuses these compiled steps.
    """
    cfg.validate()
    image = np.asarray(image, np.float32)
    mask = np.asarray(mask, np.float32)
    if mask.max() <= 0.0:
        raise InputError("the object mask is empty: nothing to reconstruct. Check the segmentation "
                         "(the alpha channel of the input, or the --mask image)")
    total_steps = cfg.steps if steps is None else steps
    fcfg = cfg.field.field_config()
    opt = make_optimizer(cfg.optim.lr, cfg.optim.beta1, cfg.optim.beta2, cfg.optim.eps)
    state = init_train_state(jax.random.PRNGKey(cfg.seed), fcfg, opt)
    ckpt_dir = Path(out_dir) / "checkpoints" if out_dir is not None else None
    if resume and ckpt_dir is not None and latest_checkpoint(ckpt_dir) is not None:
        state = restore_checkpoint(latest_checkpoint(ckpt_dir), state)
    mesh = make_mesh(devices)
    state, guidance = replicate((state, _as_pytree_callable(guidance)), mesh)
    weights = cfg.loss.weights().as_arrays()
    ph = phases(cfg)
    cache = GuidedStepCache() if step_cache is None else step_cache
    refs: Dict[int, dict] = {}
    history = []
    start = int(state.step)
    bar = progress_bar() if progress else None
    task = bar.add_task("reconstruct", total=total_steps, completed=start, losses="") if bar else None
    if bar:
        bar.start()
    try:
        for s in range(start, total_steps):
            p = phase_at(s, ph)
            if p.ref_resolution not in refs:
                refs[p.ref_resolution] = prepare_reference(image, mask, cfg, p.ref_resolution)
            state, terms = cache.step(cfg, p, opt, mesh)(state, refs[p.ref_resolution], guidance, weights)
            terms = {k: float(v) for k, v in terms.items()}
            check_finite(s, terms)
            history.append(terms)
            if bar:
                bar.update(task, advance=1, losses=" ".join(f"{k}={v:.3g}" for k, v in terms.items()))
            if callback is not None:
                callback(s, state, terms)
            if ckpt_dir is not None and ((s + 1) % cfg.checkpoint_every == 0 or s + 1 == total_steps):
                save_checkpoint(ckpt_dir, state)
    finally:
        if bar:
            bar.stop()
    return state, history
