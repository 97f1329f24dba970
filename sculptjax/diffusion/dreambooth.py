"""One-shot DreamBooth with LoRA (Ruiz et al. 2023; Hu et al. 2021), as Image Sculpting uses it.

Notation (DreamBooth eq. 1-2, DDPM epsilon-prediction loss):

    z_0       latent of the single instance image (VAE posterior mean x scaling factor)
    c_inst    conditioning of the instance prompt ``a photo of sks <class>``
    t ~ U{0..T-1}, n ~ N(0, I),  z_t = sqrt(abar_t) z_0 + sqrt(1 - abar_t) n
    L(phi)    = || eps_{theta + LoRA(phi)}(z_t, t, c_inst) - n ||^2
                + lambda_prior || eps(z^cls_t, t, c_cls) - n' ||^2    (prior preservation, optional)

With prior preservation the two terms are a ``lax.scan`` of one UNet pass over (instance, class),
so the program holds one copy of the UNet's forward and backward (its compile about halves).
Only the LoRA tree phi is trained (optax AdamW), the UNet params theta stay frozen. An optimizer
step averages the gradients of ``grad_accumulation`` micro-batches of one image each; those are
data-parallel over the devices of ``devices`` (``sculptjax.sharding``: each device runs its share
in sequence, a ``psum`` adds the gradients across devices, parameters are replicated), padded
with zero-weight micro-batches to a multiple of the device count. Defaults are
the authors' reply in their tracker: 500 steps, lr 1e-4, rank 4, batch 1 with 4 accumulation
steps (the paper says 800 steps at lr 1e-5). ``remat`` and ``precision`` ('bf16' | 'fp16',
``sculptjax.precision``) rebuild the UNet with activation checkpointing and reduced-precision
compute (frozen params cast to it; the LoRA master weights, their gradients and the optimizer
state stay float32). Under fp16 the loss is scaled by ``FP16_LOSS_SCALE`` before the backward
pass and the gradients unscaled in float32 (static loss scaling, Micikevicius et al. 2018), so
small gradients do not flush to zero in fp16's narrow range. The whole loop is one
``lax.scan``; the result saves in the diffusers LoRA format (``save_dreambooth_lora``) that
``pipe.load_lora_weights`` and :func:`sculptjax.models.lora.load_lora` read.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple, Optional

import jax
import jax.numpy as jnp
import optax
from jax import lax
from jax.sharding import PartitionSpec
from jaxtyping import Array, Float

from sculptjax.diffusion.ddim import add_noise
from sculptjax.errors import ConfigError, InputError
from sculptjax.models.lora import ATTENTION_TARGETS, LoRA, init_lora, load_lora, merge_lora, save_lora
from sculptjax.precision import PRECISION_NAMES, cast_floating, resolve_precision
from sculptjax.sharding import DATA_AXIS, DeviceSpec, make_mesh, padded_size

__all__ = ["FP16_LOSS_SCALE", "DreamBoothConfig", "DreamBoothResult", "denoising_loss", "train_dreambooth",
           "save_dreambooth_lora", "load_dreambooth_lora"]


FP16_LOSS_SCALE = 2.0 ** 12
"""The static loss scale of fp16 training: the denoising loss is O(1) and SDXL's activations
stay well below fp16's maximum (65504) divided by it."""


@dataclasses.dataclass
class DreamBoothConfig:
    """LoRA DreamBooth knobs (defaults: the authors' recommended 500 steps, lr 1e-4, rank 4, accumulation 4)."""

    steps: int = 500
    learning_rate: float = 1e-4
    rank: int = 4
    alpha: Optional[float] = None
    grad_accumulation: int = 4
    weight_decay: float = 1e-4
    prior_loss_weight: float = 1.0
    targets: tuple = ATTENTION_TARGETS
    remat: bool = False
    precision: str = "fp32"
    seed: int = 0

    def __post_init__(self):
        if self.steps < 1 or self.grad_accumulation < 1 or self.rank < 1:
            raise ConfigError("dreambooth: steps, grad_accumulation and rank must be >= 1")
        if not isinstance(self.precision, str) or self.precision.lower() not in PRECISION_NAMES:
            raise ConfigError(f"dreambooth.precision={self.precision!r} must be one of {', '.join(PRECISION_NAMES)}")


class DreamBoothResult(NamedTuple):
    """``lora``: the trained adapters; ``losses`` (steps,): the mean loss of each optimizer step."""

    lora: LoRA
    losses: Float[Array, "S"]


def denoising_loss(module, params, lora: LoRA, z0: Float[Array, "B h w C"], cond: dict, t, noise,
                   alphas_cumprod: Float[Array, "T"]) -> Float[Array, ""]:
    """Mean squared epsilon error of the LoRA-merged UNet at timesteps t (B,) with noise (B, h, w, C)."""
    p = merge_lora(params, lora)
    zt = add_noise(alphas_cumprod, z0, noise, t)
    added = {"text_embeds": cond["text_embeds"], "time_ids": cond["time_ids"]} if "text_embeds" in cond else None
    eps = module.apply({"params": p}, zt.astype(module.dtype), t, cond["encoder_hidden_states"], added_cond=added)
    return jnp.mean((eps.astype(jnp.float32) - noise.astype(jnp.float32)) ** 2)


def train_dreambooth(module, params, instance_latent: Float[Array, "h w C"], instance_cond: dict,
                     alphas_cumprod: Float[Array, "T"], cfg: DreamBoothConfig, key: jax.Array, *,
                     class_latents: Optional[Float[Array, "K h w C"]] = None, class_cond: Optional[dict] = None,
                     lora: Optional[LoRA] = None, devices: DeviceSpec = None) -> DreamBoothResult:
    """Fine-tune LoRA adapters of a UNet (module, params) on one image; returns the adapters and losses.

    ``instance_cond`` / ``class_cond``: conditioning dicts (``sdxl_conditioning`` layout) with leading
    axis 1. ``class_latents``: K prior-preservation images (one is drawn per micro-batch), or None.
    ``devices``: the micro-batches' devices (``sculptjax.sharding.make_mesh``; default all local).
    Micro-batch j of step s draws from key j of ``split(key_loop, steps · grad_accumulation)``.
    """
    if instance_latent.ndim != 3:
        raise InputError(f"train_dreambooth: instance latent must be (h, w, C), got {instance_latent.shape}")
    if (class_latents is None) != (class_cond is None):
        raise InputError("train_dreambooth: prior preservation needs both class_latents and class_cond")
    if class_cond is not None and _shapes(class_cond) != _shapes(instance_cond):
        raise InputError(f"train_dreambooth: class_cond must have the keys and shapes of instance_cond "
                         f"(both prompts encoded alike): {_shapes(class_cond)} vs {_shapes(instance_cond)}")
    if class_latents is not None and class_latents.shape[1:] != instance_latent.shape:
        raise InputError(f"train_dreambooth: class latents {class_latents.shape} must be (K,) + the instance "
                         f"latent's shape {instance_latent.shape}")
    dt = resolve_precision(cfg.precision).compute_dtype
    mod = module.clone(dtype=dt, remat=cfg.remat)
    frozen = cast_floating(params, dt)
    loss_scale = FP16_LOSS_SCALE if dt == jnp.float16 else 1.0
    k_init, k_loop = jax.random.split(key)
    lora = init_lora(k_init, params, cfg.rank, cfg.alpha, cfg.targets) if lora is None else lora
    opt = optax.adamw(cfg.learning_rate, weight_decay=cfg.weight_decay)
    T = alphas_cumprod.shape[0]
    lam = jnp.float32(cfg.prior_loss_weight)

    def loss_fn(weights, data, k):
        lr = LoRA(weights, lora.scales)
        z_inst = data["z"][None].astype(jnp.float32)
        k1, k2, k3, k4, k5 = jax.random.split(k, 5)
        t = jax.random.randint(k1, (1,), 0, T)
        noise = jax.random.normal(k2, z_inst.shape)
        if class_latents is None:
            return denoising_loss(mod, data["frozen"], lr, z_inst, data["cond"], t, noise, data["ac"])
        j = jax.random.randint(k3, (), 0, data["cls"].shape[0])
        zc = lax.dynamic_index_in_dim(data["cls"], j, keepdims=True).astype(jnp.float32)
        tc = jax.random.randint(k4, (1,), 0, T)
        # one UNet pass scanned over (instance, class): one copy of its forward and backward in the
        # program instead of two
        passes = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), (z_inst, data["cond"], t, noise),
                                        (zc, data["cls_cond"], tc, jax.random.normal(k5, zc.shape)))

        def one_pass(total, inputs):
            (z, c, tt, n), weight = inputs
            return total + weight * denoising_loss(mod, data["frozen"], lr, z, c, tt, n, data["ac"]), None

        return lax.scan(one_pass, jnp.float32(0.0), (passes, jnp.stack([jnp.float32(1.0), lam])))[0]

    grads_fn = _data_parallel_grads(loss_fn, make_mesh(devices), cfg.grad_accumulation, loss_scale)
    data = {"frozen": frozen, "z": instance_latent, "cond": instance_cond, "ac": alphas_cumprod,
            "cls": class_latents, "cls_cond": class_cond}

    def step(carry, keys):
        weights, st = carry
        loss, g = grads_fn(weights, data, keys)
        with jax.numpy_dtype_promotion("standard"):  # optax's bias correction mixes float and int32
            upd, st = opt.update(g, st, weights)
        return (optax.apply_updates(weights, upd), st), loss

    keys = jax.random.split(k_loop, cfg.steps * cfg.grad_accumulation)
    keys = keys.reshape((cfg.steps, cfg.grad_accumulation) + keys.shape[1:])
    (weights, _), losses = lax.scan(step, (lora.weights, opt.init(lora.weights)), keys)
    return DreamBoothResult(LoRA(weights, lora.scales), losses)


def _shapes(tree) -> dict:
    return {jax.tree_util.keystr(p): tuple(jnp.shape(a)) for p, a in jax.tree_util.tree_leaves_with_path(tree)}


def _data_parallel_grads(loss_fn, mesh, n_micro: int, loss_scale: float = 1.0):
    """(mean loss, mean gradient) of ``loss_fn(weights, data, key)`` over n_micro keys, the keys
    split across ``mesh`` (each device scans its share; padding keys weigh 0), data replicated.
    The backward pass sees the loss times ``loss_scale``; the gradients are divided by it again."""
    n = padded_size(n_micro, mesh)
    weight = (jnp.arange(n) < n_micro).astype(jnp.float32) / n_micro
    scale = jnp.float32(loss_scale)

    def local(weights, data, keys, w):
        def micro(acc, kw):
            k, wk = kw
            scaled, g = jax.value_and_grad(lambda *a: loss_fn(*a) * scale)(weights, data, k)
            return jax.tree_util.tree_map(lambda a, b: a + (wk / scale) * b.astype(jnp.float32), acc, g), \
                wk * scaled / scale

        zero = jax.tree_util.tree_map(jnp.zeros_like, weights)
        g, losses = lax.scan(micro, zero, (keys, w))
        return lax.psum(jnp.sum(losses), DATA_AXIS), lax.psum(g, DATA_AXIS)

    whole, split = PartitionSpec(), PartitionSpec(DATA_AXIS)
    sharded = jax.shard_map(local, mesh=mesh, in_specs=(whole, whole, split, split), out_specs=(whole, whole),
                            check_vma=False)

    def grads(weights, data, keys):
        if n > n_micro:
            keys = jnp.concatenate([keys, jnp.repeat(keys[-1:], n - n_micro, axis=0)])
        return sharded(weights, data, keys, weight)

    return grads


def save_dreambooth_lora(path, lora: LoRA) -> None:
    """Write the UNet adapters as ``pytorch_lora_weights.safetensors`` (diffusers / PEFT keys)."""
    save_lora(path, {"unet": lora})


def load_dreambooth_lora(path, unet_params) -> LoRA:
    """Read UNet adapters from a diffusers LoRA file (text-encoder adapters in it are skipped)."""
    return load_lora(path, {"unet": unet_params}, skip=("text_encoder", "text_encoder_2"))["unet"]
