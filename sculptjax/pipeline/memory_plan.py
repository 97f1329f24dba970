"""Memory plans: XLA's memory analysis of a stage's own compiled program, with abstract parameters.

A plan lowers and compiles the jitted program a stage runs, on ``jax.ShapeDtypeStruct`` trees
(parameters built from the architectures' configs with ``jax.eval_shape``: no weights are read and
nothing is allocated), and reads ``compiled.memory_analysis()``:

    argument_bytes   the program's inputs (parameters, latents, conditioning, optimiser state)
    output_bytes     its results;  alias_bytes: outputs that reuse an input's buffer (donation)
    temp_bytes       the temporaries of XLA's buffer assignment (activations, scan carries, ...)
    peak_bytes       placed arguments + output + temp - alias: what a device holds while the program
                     runs (its inputs stay allocated, XLA allocates the temporaries as one block);
                     the placed arguments are all the caller passes, read or not (``jax.jit`` drops
                     an unread argument from the program, not from the device)
    xla_peak_bytes   XLA's own ``peak_memory_in_bytes`` where the backend reports one (XLA:CPU's
                     counts the arguments and leaves out most temporaries: kept for reference)

The figures are the compiling backend's: planned on the CPU they are XLA:CPU's buffer assignment of
the CPU program, which a GPU compile of the same program differs from (fusion, the convolution and
attention kernels' workspaces, the allocator's rounding); ``benchmarks/gpu.py`` measures the error
on a GPU (``docs/precision.md``, "Memory plan"). bf16 / fp16 programs planned on the CPU are
compiled as an accelerator would run them (``plan_compiler_options``).
"""

from __future__ import annotations

import time
from typing import Any, Callable, Iterable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["StagePlan", "abstract_tree", "abstract_params", "tree_nbytes", "plan_program", "plan_of_compiled",
           "plan_compiler_options", "ACCELERATOR_LIKE_CPU_OPTIONS",
           "plans_json", "plan_table", "device_bytes_limit", "memory_warning", "largest", "GIB"]

GIB = float(2 ** 30)


class StagePlan(NamedTuple):
    """The planned memory of one stage's program (bytes; see the module docstring).

    ``stage``: its name (``reconstruct/...``, ``dreambooth/...``, ``enhance/...``, ``segment/...``,
    ``metrics/...``); ``precision``: the precision it was planned in; ``params_bytes``: the
    networks' parameters among its arguments; ``compile_s``: seconds spent lowering and compiling;
    ``what``: the program and its sizes in words.
    """

    stage: str
    precision: str
    params_bytes: int
    argument_bytes: int
    output_bytes: int
    temp_bytes: int
    alias_bytes: int
    peak_bytes: int
    compile_s: float
    what: str = ""
    xla_peak_bytes: int = 0

    def to_dict(self) -> dict:
        return dict(self._asdict())


def abstract_tree(tree, dtype=None):
    """``tree`` as ``jax.ShapeDtypeStruct`` leaves; floating leaves take ``dtype`` when given."""
    def leaf(a):
        dt = jnp.dtype(a.dtype)
        if dtype is not None and jnp.issubdtype(dt, jnp.floating):
            dt = jnp.dtype(dtype)
        return jax.ShapeDtypeStruct(tuple(a.shape), dt)

    return jax.tree_util.tree_map(leaf, tree)


def abstract_params(module, *init_args, dtype=None, **init_kwargs):
    """The parameter tree of ``module.init(key, *init_args, **init_kwargs)`` as ShapeDtypeStructs in
    ``dtype`` (floating leaves), from ``jax.eval_shape``: no parameter is computed or allocated.
    The trace is kept per module and argument shapes (``models.convert.init_template``): the plans
    that share a network (the SDXL UNet of DreamBooth and of each enhancement program) trace its
    init once, and so does a loader of the same architecture."""
    from sculptjax.models.convert import init_template

    return abstract_tree(init_template(module, *init_args, **init_kwargs), dtype)


def tree_nbytes(tree) -> int:
    """Bytes of every array leaf of ``tree`` (arrays or ShapeDtypeStructs; None leaves count 0;
    modules and other static leaves are skipped)."""
    return int(sum(int(np.prod(a.shape)) * jnp.dtype(a.dtype).itemsize for a in jax.tree_util.tree_leaves(tree)
                   if hasattr(a, "shape") and hasattr(a, "dtype")))


def plan_of_compiled(stage: str, compiled, *, params_bytes: int, precision: str, compile_s: float = 0.0,
                     what: str = "", placed_bytes: int = 0) -> StagePlan:
    """The StagePlan of a ``jax.stages.Compiled`` program (its ``memory_analysis()``);
    ``placed_bytes``: all the arguments the caller places (at least the program's own)."""
    m = compiled.memory_analysis()
    arg, out = int(m.argument_size_in_bytes), int(m.output_size_in_bytes)
    tmp, alias = int(m.temp_size_in_bytes), int(m.alias_size_in_bytes)
    xla_peak = int(getattr(m, "peak_memory_in_bytes", 0) or 0)
    peak = max(arg, int(placed_bytes)) + out + tmp - alias
    return StagePlan(stage, precision, int(params_bytes), arg, out, tmp, alias, peak, float(compile_s), what,
                     xla_peak)


ACCELERATOR_LIKE_CPU_OPTIONS = {"xla_disable_hlo_passes": "while-loop-invariant-code-motion"}
"""XLA options of a reduced-precision plan compiled on the CPU (see ``plan_compiler_options``)."""


def plan_compiler_options(precision: str, backend: Optional[str] = None) -> Optional[dict]:
    """The XLA options a plan compiles with: none, except for bf16 / fp16 on the CPU.

    XLA:CPU has no bf16 / fp16 matrix kernels: it converts such weights to float32 before each
    product, and its while-loop invariant code motion then hoists the converted copies of every
    weight out of the sampling and training loops, a float32 copy of the whole UNet that an
    accelerator with bf16 kernels never makes. A reduced-precision plan on the CPU therefore keeps
    the conversions in the loop (the pass off), so that it plans the program an accelerator runs.
    """
    backend = backend or jax.default_backend()
    if backend == "cpu" and precision in ("bf16", "fp16"):
        return dict(ACCELERATOR_LIKE_CPU_OPTIONS)
    return None


def plan_program(stage: str, jitted: Callable, args: Sequence[Any], *, params: Any, precision: str,
                 what: str = "", compiler_options: Any = "auto") -> StagePlan:
    """Lower and compile ``jitted`` (a ``jax.jit`` function) on ``args`` (ShapeDtypeStruct trees or
    arrays) and return its StagePlan; ``params``: the argument trees that are network parameters;
    ``compiler_options``: XLA options of the compile ('auto': ``plan_compiler_options``)."""
    if compiler_options == "auto":
        compiler_options = plan_compiler_options(precision)
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile(compiler_options=compiler_options)
    return plan_of_compiled(stage, compiled, params_bytes=tree_nbytes(params), precision=precision,
                            compile_s=time.perf_counter() - t0, what=what, placed_bytes=tree_nbytes(args))


def plans_json(plans: Iterable[StagePlan], **meta) -> dict:
    """``{"stages": [plan dicts], **meta}``: what ``sculptjax plan --json`` writes."""
    return {"stages": [p.to_dict() for p in plans], **meta}


def plan_table(plans: Sequence[StagePlan]) -> str:
    """A fixed-width table of the plans in GiB: stage, precision, parameters, arguments, temporaries,
    outputs, peak."""
    head = f"{'stage':34s} {'prec':5s} {'params':>8s} {'args':>8s} {'temp':>8s} {'out':>8s} {'peak':>8s}  (GiB)"
    rows = [head, "-" * len(head)]
    for p in plans:
        g = [f"{v / GIB:8.2f}" for v in (p.params_bytes, p.argument_bytes, p.temp_bytes, p.output_bytes,
                                          p.peak_bytes)]
        rows.append(f"{p.stage:34s} {p.precision:5s} {' '.join(g)}")
    return "\n".join(rows)


def device_bytes_limit(device=None) -> Optional[int]:
    """``device.memory_stats()["bytes_limit"]`` (default: the first local device), or None where the
    backend reports none (the CPU)."""
    device = device or jax.local_devices()[0]
    try:
        stats = device.memory_stats() or {}
    except Exception:  # backends without memory statistics raise instead of returning None
        return None
    limit = stats.get("bytes_limit")
    return int(limit) if limit else None


def memory_warning(plans: Sequence[StagePlan], limit: Optional[int]) -> Optional[str]:
    """One line naming the stages whose planned peak exceeds ``limit`` bytes, or None when all fit
    (or the device reports no limit)."""
    if not limit or not plans:
        return None
    over = [p for p in plans if p.peak_bytes > limit]
    if not over:
        return None
    worst = max(over, key=lambda p: p.peak_bytes)
    names = ", ".join(f"{p.stage} {p.peak_bytes / GIB:.1f}" for p in over)
    return (f"the device reports {limit / GIB:.1f} GiB but {len(over)} stage(s) plan more (GiB): {names}; "
            f"{worst.stage} may run out of memory: use a smaller enhance.size, --precision bf16, or more devices")


def largest(plans: Sequence[StagePlan]) -> Optional[StagePlan]:
    """The plan with the largest peak (None for no plans)."""
    return max(plans, key=lambda p: p.peak_bytes) if plans else None
