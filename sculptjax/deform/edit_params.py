"""An edit spec's numbers as a pytree: what ``make_edit_fn``'s function is a function of.

``edit_params(spec)`` is a tuple with one dict per op of ``spec.ops``, in order; each dict holds
that op's traced numbers under the spec's own keys, as arrays:

    pose       {"rotate_deg": (3,)}
    rotate     {"degrees": (), "axis": (3,) when given as a vector, "center": (3,) when given}
    translate  {"by": (3,)}
    scale      {"factor": () or (3,), "center": (3,) when given}
    drag       {"by": (3,)} or {"targets": (B, 3)}
    cage       {"move": ({"by": (3,)}, ...)}          one dict per move, in order
    lattice    {"move": ({"by": (3,)}, ...)}
    add        {"transform": {"translate": (3,), "rotate_deg": (3,), "scale": ()}}  (defaults 0, 0, 1)
    carve      {}

so ``params[0]["degrees"]`` is the first op's angle. Everything else is static (part of the
compiled program's structure): names (axis x|y|z, frame, joint, skinning, target, mold, mesh),
selections (a drag's vertex ids and regions ``near``/``radius``, cage vertex and lattice indices),
sizes that shape a precomputation (lattice resolution and padding, cage offset, an added
primitive's size and colour, ARAP ``max_iters``/``tol``) and every op up to the last ``carve``:
carving changes the topology on the host, so the ops before it (and the carve) are applied once,
with the spec's numbers, and their dicts are empty.
"""

from __future__ import annotations

from typing import Any, Dict, Tuple

import jax.numpy as jnp

from sculptjax.deform.edit_spec import EditSpec

__all__ = ["EditParams", "edit_params", "op_params", "static_prefix"]

EditParams = Tuple[Dict[str, Any], ...]


def static_prefix(spec: EditSpec) -> int:
    """Number of leading ops whose numbers stay static: up to and including the last carve."""
    last = [i for i, op in enumerate(spec.ops) if op.op == "carve"]
    return last[-1] + 1 if last else 0


def _moves(moves, dtype):
    return {"move": tuple({"by": jnp.asarray(m["by"], dtype)} for m in moves)}


def op_params(op, dtype=jnp.float32) -> Dict[str, Any]:
    """One op's numbers (its dict of ``edit_params``, also for ops before a carve)."""
    p, arr = op.params, (lambda x: jnp.asarray(x, dtype))
    if op.op == "pose":
        return {"rotate_deg": arr(p["rotate_deg"])}
    if op.op == "rotate":
        out = {"degrees": arr(p["degrees"])}
        if not isinstance(p.get("axis", "z"), str):
            out["axis"] = arr(p["axis"])
        if "center" in p:
            out["center"] = arr(p["center"])
        return out
    if op.op == "translate":
        return {"by": arr(p["by"])}
    if op.op == "scale":
        out = {"factor": arr(p["factor"])}
        if "center" in p:
            out["center"] = arr(p["center"])
        return out
    if op.op == "drag":
        return {"targets": arr(p["targets"])} if "targets" in p else {"by": arr(p["by"])}
    if op.op in ("cage", "lattice"):
        return _moves(p["move"], dtype)
    if op.op == "add":
        t = p.get("transform", {})
        return {"transform": {"translate": arr(t.get("translate", [0.0, 0.0, 0.0])),
                              "rotate_deg": arr(t.get("rotate_deg", [0.0, 0.0, 0.0])),
                              "scale": arr(t.get("scale", 1.0))}}
    return {}  # carve: topology


def edit_params(spec: EditSpec, *, dtype=jnp.float32) -> EditParams:
    """The spec's traced numbers: a tuple with one dict per op (module docstring), arrays of ``dtype``.

    The function ``make_edit_fn(spec, mesh)`` returns takes this pytree (or one of the same
    structure and shapes); its structure depends on the spec's ops and keys alone.
    """
    n = static_prefix(spec)
    return tuple({} if i < n else op_params(op, dtype) for i, op in enumerate(spec.ops))
