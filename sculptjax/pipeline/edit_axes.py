"""Edit numbers as sweep axes: ``edit.ops[i].KEY...=VALUE`` overrides of a spec's numbers.

A run's overrides may set numbers of its case's edit spec, beside the pipeline config's keys:

    edit.ops[0].degrees=30              op 0's angle (a rotate)
    edit.ops[1].rotate_deg[2]=-15       component 2 of op 1's Euler angles (a pose)
    edit.ops[0].by=[0, 0.1, 0]          a whole vector (a translate or a drag)
    edit.ops[2].move[0].by[2]=0.2       a cage or lattice move
    edit.ops[3].transform.translate[0]=0.3   an added object's placement

The path after ``edit.ops[i]`` walks ``deform.edit_params(spec)[i]`` (its docstring lists every
op's numbers; the keys are the spec's own): ``.key`` enters a dict or tuple field, ``[j]`` an
item of a tuple or a component of a vector. Only traced numbers can be set: selections, names,
sizes and everything up to a carve are static (they shape the program) and are refused.

Runs that differ only in such numbers share one program: ``render_edit_grid`` maps
``make_edit_fn`` and ``render`` with ``jax.vmap`` over the stacked numbers of all of them, one call
for the coarse renders of the whole grid (``pipeline/group.py``).
"""

from __future__ import annotations

import re
from typing import List, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np
import yaml

from sculptjax.core import Camera, Mesh, Scene, SceneObject, Skeleton
from sculptjax.errors import ConfigError

__all__ = ["EDIT_PREFIX", "split_edit_overrides", "parse_edit_override", "edit_numbers", "edit_number_paths",
           "edited_mesh", "render_edit_grid"]

EDIT_PREFIX = "edit."
_PATH = re.compile(r"^edit\.ops\[(\d+)\]((?:\.[A-Za-z_]\w*|\[\d+\])+)$")
_STEP = re.compile(r"\.([A-Za-z_]\w*)|\[(\d+)\]")


def split_edit_overrides(overrides: Sequence[str]) -> Tuple[Tuple[str, ...], Tuple[str, ...]]:
    """(pipeline config overrides, edit-number overrides ``edit....=v``), each in the given order."""
    config = tuple(o for o in overrides if not o.startswith(EDIT_PREFIX))
    return config, tuple(o for o in overrides if o.startswith(EDIT_PREFIX))


def parse_edit_override(override: str) -> Tuple[int, Tuple, np.ndarray]:
    """``edit.ops[i].path=value`` -> (op index, path steps (str keys / int items), value array)."""
    key, sep, text = override.partition("=")
    m = _PATH.match(key.strip())
    if not sep or m is None:
        raise ConfigError(f"edit override {override!r}: write edit.ops[INDEX].KEY[.KEY|[J]...]=VALUE, "
                          "e.g. edit.ops[0].degrees=30 or edit.ops[1].rotate_deg[2]=-15")
    steps = tuple(int(i) if i else k for k, i in _STEP.findall(m.group(2)))
    try:
        value = np.asarray(yaml.safe_load(text), np.float64)
    except (yaml.YAMLError, TypeError, ValueError):
        raise ConfigError(f"edit override {override!r}: the value must be a number or a list of numbers") from None
    if value.dtype.kind not in "fiu" or not np.isfinite(value).all():
        raise ConfigError(f"edit override {override!r}: the value must be finite numbers, got {text!r}")
    return int(m.group(1)), steps, value


def edit_number_paths(params) -> List[str]:
    """Every settable path of an ``edit_params`` pytree, as ``edit.ops[i]...`` strings."""
    out = []
    for path, leaf in jax.tree_util.tree_leaves_with_path(params):
        i, rest = path[0].idx, "".join(f".{p.key}" if hasattr(p, "key") else f"[{p.idx}]" for p in path[1:])
        out.append(f"edit.ops[{i}]{rest}" + (f" (shape {tuple(leaf.shape)})" if leaf.shape else ""))
    return out


def _set(node, steps, value, override, where):
    """A copy of the params subtree ``node`` with ``steps`` set to ``value``."""
    if not steps:
        leaf = np.asarray(node)
        if value.shape != leaf.shape:
            raise ConfigError(f"edit override {override!r}: {where} has shape {leaf.shape}, got a value of "
                              f"shape {value.shape}")
        return jnp.asarray(value, leaf.dtype)
    s, rest = steps[0], steps[1:]
    if isinstance(node, dict) and isinstance(s, str) and s in node:
        return {**node, s: _set(node[s], rest, value, override, f"{where}.{s}")}
    if isinstance(node, tuple) and isinstance(s, int) and s < len(node):
        return node[:s] + (_set(node[s], rest, value, override, f"{where}[{s}]"),) + node[s + 1:]
    leaf = None if isinstance(node, (dict, tuple)) else np.asarray(node)
    if leaf is not None and isinstance(s, int) and not rest and leaf.ndim == 1 and s < leaf.shape[0]:
        if value.shape != ():
            raise ConfigError(f"edit override {override!r}: {where}[{s}] is one number, got shape {value.shape}")
        return jnp.asarray(leaf.copy(), leaf.dtype).at[s].set(float(value))
    raise ConfigError(f"edit override {override!r}: {where} has no traced number {s!r}")


def edit_numbers(spec, overrides: Sequence[str], *, dtype=jnp.float32):
    """``deform.edit_params(spec)`` with the numbers of ``overrides`` (``edit.ops[i]...=v``) set.

    Raises ConfigError naming the override and listing the settable paths when one does not exist.
    """
    from sculptjax.deform import edit_params

    params = edit_params(spec, dtype=dtype)
    for o in overrides:
        i, steps, value = parse_edit_override(o)
        if i >= len(params) or not params[i]:
            what = "it has no op" if i >= len(params) else f"op {i} ({spec.ops[i].op}) has no traced numbers"
            paths = ", ".join(edit_number_paths(params)) or "none"
            raise ConfigError(f"edit override {o!r}: {what}; settable: {paths}")
        try:
            params = params[:i] + (_set(params[i], steps, value, o, f"edit.ops[{i}]"),) + params[i + 1:]
        except ConfigError as e:
            raise ConfigError(f"{e}; settable: {', '.join(edit_number_paths(params))}") from None
    return params


def edited_mesh(spec, mesh: Mesh, overrides: Sequence[str], *, skeleton: Optional[Skeleton] = None):
    """``spec`` applied to ``mesh`` with the numbers of ``overrides``: (merged world Mesh, log lines).

    The same program as ``apply_edits`` (``deform.build_edit_program``), run at other numbers.
    """
    from sculptjax.deform import build_edit_program

    program = build_edit_program(spec, mesh, skeleton=skeleton)
    params = edit_numbers(spec, overrides, dtype=program.dtype)
    _, infos = program.state(params)
    n_static = len(program.reference.log) - len(program.steps)
    log = list(program.reference.log[:n_static]) + [s.log(info) for (s, _, _), info in zip(program.steps, infos)]
    return program.mesh(params), [f"numbers: {' '.join(overrides)}"] + log


def render_edit_grid(spec, mesh: Mesh, overrides: Sequence[Sequence[str]], camera: Camera, *,
                     skeleton: Optional[Skeleton] = None, shading: str = "albedo",
                     outputs: Sequence[str] = ("rgb", "mask", "depth", "control_depth")):
    """The coarse renders of ``spec`` on ``mesh`` at N settings of its numbers, in one vmapped call.

    ``overrides[n]``: setting n's ``edit.ops[i]...=v`` strings. Returns a ``raster.RenderResult``
    whose fields carry a leading axis N ((N, H, W, 3) rgb, (N, H, W) mask / depth / control
    depth), the per-setting ``render`` of ``make_edit_fn(spec, mesh)(numbers)`` from ``camera``.
    """
    from sculptjax.deform import build_edit_program
    from sculptjax.raster import render, render_precompute

    program = build_edit_program(spec, mesh, skeleton=skeleton)
    program.merged_template  # noqa: B018  (the host merge, before the trace)
    batch = [edit_numbers(spec, o, dtype=program.dtype) for o in overrides]
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *batch)
    eye = jnp.eye(4, dtype=jnp.float32)

    def scene_of(params):
        return Scene.create([SceneObject(program.mesh(params), eye, "edited")], camera)

    # one raster plan measured over every setting: the vmapped program is compiled once
    meshes = jax.jit(jax.vmap(program.mesh))(stacked)
    pre = [render_precompute(Scene.create([SceneObject(program.merged_template.replace(vertices=v), eye, "edited")],
                                          camera)) for v in meshes.vertices]
    plan = pre[0].plan
    for p in pre[1:]:
        plan = plan.merge(p.plan)
    pre = pre[0]._replace(plan=plan)
    fn = jax.jit(jax.vmap(lambda p: render(scene_of(p), shading=shading, precomputed=pre, outputs=tuple(outputs))))
    return fn(stacked)
