"""Plug-and-Play feature injection (Tumanyan et al. 2023), explicit and jit-friendly.

Two injection *sites* exist in the UNet, named with diffusers' module names:

* a resnet, e.g. ``"up_blocks.0.resnets.1"``: the output of its ``conv2`` (before the skip
  connection is added), a (B, H, W, C) tensor;
* a self-attention, e.g. ``"up_blocks.1.attentions.2.transformer_blocks.0.attn1"``: its query and
  key projections (the outputs of ``to_q`` and ``to_k``, before the split into heads), each
  (B, N, inner) with N = H * W tokens in row-major order.

Batch layout. The batch is ``n_streams`` equal contiguous chunks of b elements each (B = n_streams b).
Chunk ``source`` is the source stream; chunks in ``targets`` are overwritten with it. The official
Image Sculpting / PnP code uses ``n_streams=3`` laid out ``[source, uncond, cond]``: source = 0,
targets = (1, 2). When ``features`` holds a tensor for a site (captured in an earlier pass, of
shape (b, ...)), it is the source instead of chunk ``source``.

What is static and what is traced. :class:`InjectionPlan` (which sites, the layout, whether to
capture) is static: changing it recompiles. The two gates of :class:`Injection` are traced booleans
— one for the resnet group (tau_f in the paper), one for the attention group (tau_A) — so a sampler
can switch injection per step inside ``lax.scan`` without recompiling.

Captured tensors (when ``plan.capture``) are the values *before* injection, under the keys
``"<resnet name>"`` and ``"<attn name>.to_q"`` / ``"<attn name>.to_k"``.
"""

from __future__ import annotations

import dataclasses
from typing import Dict, Optional, Tuple

import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Bool

from sculptjax.errors import ConfigError

__all__ = ["InjectionPlan", "Injection", "pnp_plan", "inject_site", "shared_source_gate", "source_chunk"]


@dataclasses.dataclass(frozen=True)
class InjectionPlan:
    """Static description of the injection sites and the batch layout (hashable)."""

    resnets: Tuple[str, ...] = ()
    attentions: Tuple[str, ...] = ()
    capture: bool = False
    n_streams: int = 3
    source: int = 0
    targets: Tuple[int, ...] = (1, 2)

    def __post_init__(self):
        object.__setattr__(self, "resnets", tuple(self.resnets))
        object.__setattr__(self, "attentions", tuple(self.attentions))
        object.__setattr__(self, "targets", tuple(int(t) for t in self.targets))
        if self.n_streams < 1:
            raise ConfigError(f"InjectionPlan.n_streams must be >= 1, got {self.n_streams}")
        bad = [i for i in (self.source, *self.targets) if not 0 <= i < self.n_streams]
        if bad:
            raise ConfigError(f"InjectionPlan: stream indices {bad} out of range for n_streams={self.n_streams}")
        if self.source in self.targets:
            raise ConfigError(f"InjectionPlan: the source stream {self.source} is also a target")
        for name in self.attentions:
            if not name.endswith("attn1"):
                raise ConfigError(f"InjectionPlan.attentions names self-attention modules (…attn1); got {name!r}")


@struct.dataclass
class Injection:
    """An injection plan (static) with its traced gates and optional precomputed source features.

    ``inject_resnets`` / ``inject_attentions``: scalar bool arrays, or None for capture only.
    """

    plan: InjectionPlan = struct.field(pytree_node=False)
    inject_resnets: Optional[Bool[Array, ""]] = None
    inject_attentions: Optional[Bool[Array, ""]] = None
    features: Optional[Dict[str, Array]] = None


def pnp_plan(up_resnets, up_attn1, *, capture: bool = False, n_streams: int = 3, source: int = 0,
             targets: Tuple[int, ...] = (1, 2)) -> InjectionPlan:
    """Convenience constructor; see :meth:`UNet2DCondition.site_names` for the names a UNet has."""
    return InjectionPlan(tuple(up_resnets), tuple(up_attn1), capture, n_streams, source, targets)


def source_chunk(x: Optional[Array], plan: InjectionPlan) -> Optional[Array]:
    """The source stream's chunk (b, ...) of a batch of plan.n_streams chunks (None passes)."""
    if x is None:
        return None
    if x.shape[0] % plan.n_streams:
        raise ConfigError(f"injection: batch {x.shape[0]} is not a multiple of n_streams={plan.n_streams}")
    b = x.shape[0] // plan.n_streams
    return x[plan.source * b:(plan.source + 1) * b]


def _overwrite(x: Array, src: Array, plan: InjectionPlan, gate) -> Array:
    b = source_chunk(x, plan).shape[0]
    xs = x.reshape((plan.n_streams, b) + x.shape[1:])
    if src.shape != xs.shape[1:]:
        raise ConfigError(f"injection: source features have shape {src.shape}, site wants {xs.shape[1:]}")
    # one elementwise select (static target mask and the traced gate), which XLA fuses with its
    # neighbours, instead of a gather and a scatter of the target chunks
    is_target = np.isin(np.arange(plan.n_streams), plan.targets).reshape((-1,) + (1,) * (xs.ndim - 1))
    take_src = jnp.logical_and(jnp.asarray(gate, jnp.bool_), is_target)
    return jnp.where(take_src, src.astype(x.dtype)[None], xs).reshape(x.shape)


def inject_site(inj: Optional[Injection], name: str, x: Array, group: str,
                key: Optional[str] = None) -> Tuple[Array, Dict[str, Array]]:
    """Capture and/or overwrite the tensor ``x`` at site ``name`` (group 'resnets' or 'attentions').

    ``key`` is the capture / features key (defaults to ``name``). Returns (x', captured).
    """
    if inj is None:
        return x, {}
    plan = inj.plan
    if name not in (plan.resnets if group == "resnets" else plan.attentions):
        return x, {}
    key = key or name
    captured = {key: x} if plan.capture else {}
    gate = inj.inject_resnets if group == "resnets" else inj.inject_attentions
    if gate is None:
        return x, captured
    if inj.features is not None and key in inj.features:
        src = inj.features[key]
    else:
        src = source_chunk(x, plan)
    return _overwrite(x, src, plan, gate), captured


def shared_source_gate(inj: Optional[Injection], name: str, group: str) -> Optional[Bool[Array, ""]]:
    """The gate of site ``name`` (group 'resnets' or 'attentions') when, with it on, every stream's
    injected value is the source's own, so that it can be computed for the source alone; else None.

    That holds when the site is injected from the batch itself (no ``features`` for it), nothing is
    captured, and every stream is the source or a target (the official [source, uncond, cond]).
    Attention then has one set of weights for all streams; a resnet one ``conv2`` output.
    """
    gate = None if inj is None else (inj.inject_resnets if group == "resnets" else inj.inject_attentions)
    if gate is None or name not in (inj.plan.resnets if group == "resnets" else inj.plan.attentions):
        return None
    plan = inj.plan
    if plan.capture or set(plan.targets) | {plan.source} != set(range(plan.n_streams)):
        return None
    keys = (name,) if group == "resnets" else (name + ".to_q", name + ".to_k")
    if inj.features is not None and any(k in inj.features for k in keys):
        return None
    return jnp.asarray(gate, jnp.bool_)
