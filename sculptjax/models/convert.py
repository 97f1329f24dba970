"""The shared strict converter from torch state dicts to Flax parameter trees.

Every loader in ``sculptjax.models`` goes through :func:`torch_to_flax`. Module trees mirror the
torch module names of diffusers / transformers, so the mapping is mechanical:

==============================================  ==============================================
torch key                                       flax path
==============================================  ==============================================
``down_blocks.0.resnets.1.conv1.weight``        ``('down_blocks_0', 'resnets_1', 'conv1', 'kernel')``
``...norm1.weight`` (GroupNorm / LayerNorm)     ``(..., 'norm1', 'scale')``
``...token_embedding.weight`` (nn.Embedding)    ``(..., 'token_embedding', 'embedding')``
``...bias``                                     ``(..., 'bias')``
==============================================  ==============================================

A numeric path component is joined to the name before it (``blocks.0`` -> ``blocks_0``). Which of
``kernel`` / ``scale`` / ``embedding`` a torch ``weight`` becomes is read off the template (the
tree ``module.init`` or ``jax.eval_shape(module.init, ...)`` gives). Layouts:

* conv ``(O, I, kh, kw)`` -> ``(kh, kw, I, O)`` (HWIO, NHWC convolutions);
* linear ``(out, in)`` -> ``(in, out)``;
* a 1x1 conv stored as linear (or the reverse) is reshaped when the template asks for it;
* norms, embeddings, biases and other tensors keep their layout.

Anything missing, unexpected or mis-shaped raises :class:`~sculptjax.errors.WeightsError` naming
the key(s) and the file.
"""

from __future__ import annotations

import functools
import re
from typing import Any, Callable, Dict, Iterable, Mapping, Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from sculptjax.errors import WeightsError
from sculptjax.models.layers import shapes_only_init

__all__ = [
    "torch_key_to_flax_path",
    "flax_path_to_torch_key",
    "flatten_params",
    "unflatten_params",
    "torch_to_flax",
    "flax_to_torch",
    "init_template",
]

_WEIGHT_LEAVES = ("kernel", "scale", "embedding", "weight")
_MAX_LISTED = 12


def torch_key_to_flax_path(key: str) -> Tuple[str, ...]:
    """Module path of a torch key without its leaf renamed: ``a.0.b.weight`` -> ``('a_0','b','weight')``."""
    parts = key.split(".")
    out: list[str] = []
    for p in parts:
        if p.isdigit() and out:
            out[-1] = f"{out[-1]}_{p}"
        else:
            out.append(p)
    return tuple(out)


def flax_path_to_torch_key(path: Tuple[str, ...]) -> str:
    """Inverse of the name mapping (leaf included): ``('a_0','b','kernel')`` -> ``a.0.b.weight``."""
    parts = []
    for i, p in enumerate(path):
        if i == len(path) - 1 and p in ("kernel", "scale", "embedding"):
            parts.append("weight")
            continue
        m = re.fullmatch(r"(.+)_(\d+)", p)
        parts.append(f"{m.group(1)}.{m.group(2)}" if m else p)
    return ".".join(parts)


def flatten_params(tree: Mapping) -> Dict[Tuple[str, ...], Any]:
    """Nested dict -> {path tuple: leaf}."""
    out: Dict[Tuple[str, ...], Any] = {}

    def rec(node, prefix):
        if isinstance(node, Mapping):
            for k, v in node.items():
                rec(v, prefix + (str(k),))
        else:
            out[prefix] = node

    rec(tree, ())
    return out


def unflatten_params(flat: Mapping[Tuple[str, ...], Any]) -> Dict[str, Any]:
    """{path tuple: leaf} -> nested dict."""
    out: Dict[str, Any] = {}
    for path, leaf in flat.items():
        node = out
        for p in path[:-1]:
            node = node.setdefault(p, {})
        node[path[-1]] = leaf
    return out


def _to_layout(arr: np.ndarray, leaf: str, want: Tuple[int, ...]) -> np.ndarray:
    """Transpose / reshape one torch tensor into the flax layout the template leaf wants."""
    if leaf == "kernel":
        if arr.ndim == 4:  # conv OIHW -> HWIO
            arr = np.transpose(arr, (2, 3, 1, 0))
            if len(want) == 2 and arr.shape[:2] == (1, 1):  # 1x1 conv used as a Dense
                arr = arr[0, 0]
        elif arr.ndim == 2:  # linear (out, in) -> (in, out)
            arr = arr.T
            if len(want) == 4 and tuple(want[:2]) == (1, 1):  # linear used as a 1x1 conv
                arr = arr[None, None]
        elif arr.ndim == 3:  # conv1d (O, I, k) -> (k, I, O)
            arr = np.transpose(arr, (2, 1, 0))
    return arr


def init_template(module, *args, method=None, **kwargs) -> Dict[str, Any]:
    """``jax.eval_shape(module.init, PRNGKey(0), *args, method=method, **kwargs)['params']``: the
    parameter tree of ``module`` as ``jax.ShapeDtypeStruct`` leaves.

    The init is traced under ``layers.shapes_only_init``: the parameters are zeros of their shapes
    and dtypes, and no initialiser is evaluated. Tracing a large module's init still takes seconds,
    so the tree is kept per (module, method, argument shapes and dtypes): loading another checkpoint
    of the same architecture and dtype reuses it. Only the arguments' shapes and dtypes reach the
    trace (array leaves, ``None`` allowed); with another kind of leaf, or an unhashable module, it
    is traced afresh. A fresh copy of the nested dicts is returned each time."""
    leaves, treedef = jax.tree_util.tree_flatten((args, kwargs))
    if all(hasattr(a, "shape") and hasattr(a, "dtype") for a in leaves) and _hashable((module, method)):
        specs = tuple(jax.ShapeDtypeStruct(tuple(a.shape), a.dtype, weak_type=bool(getattr(a, "weak_type", False)))
                      for a in leaves)
        return jax.tree_util.tree_map(lambda x: x, _cached_template(module, method, treedef, specs))
    return _trace_template(module, method, args, kwargs)


def _hashable(x) -> bool:
    try:
        hash(x)
    except TypeError:
        return False
    return True


def _trace_template(module, method, args, kwargs):
    extra = {} if method is None else {"method": method}
    # the key is made inside the trace: a concrete one would compile programs of its own
    with shapes_only_init():
        return jax.eval_shape(lambda a, kw: module.init(jax.random.PRNGKey(0), *a, **extra, **kw), args,
                              kwargs)["params"]


@functools.lru_cache(maxsize=32)
def _cached_template(module, method, treedef, specs):
    args, kwargs = jax.tree_util.tree_unflatten(treedef, specs)
    return _trace_template(module, method, args, kwargs)


def torch_to_flax(
    state_dict: Mapping[str, Any],
    template: Mapping,
    *,
    file: Optional[str] = None,
    key_map: Optional[Callable[[str], Optional[str]]] = None,
    ignore: Iterable[str] = (),
    dtype: Any = None,
) -> Dict[str, Any]:
    """Convert a torch state dict into a Flax params tree shaped exactly like ``template``.

    Args:
      state_dict: torch key -> array (numpy, torch tensor or anything ``np.asarray`` takes).
      template: the Flax params tree (arrays or ``jax.ShapeDtypeStruct``), e.g.
        ``jax.eval_shape(module.init, key, *example)['params']``.
      file: the file (or folder) the state dict came from, named in error messages.
      key_map: optional rename applied to every torch key first (e.g. strip ``text_model.``);
        returning ``None`` drops the key (buffers such as ``position_ids``).
      ignore: regular expressions of torch keys that may be present and are dropped.
      dtype: parameter dtype of the result; ``None`` keeps each template leaf's dtype.

    Returns:
      A nested dict of ``jnp`` arrays with the template's structure.

    Raises:
      WeightsError: naming every missing, unexpected and mis-shaped key, and the file.
    """
    where = f" in {file}" if file else ""
    flat_t = flatten_params(template)
    ignore_res = [re.compile(p) for p in ignore]
    # module path (without leaf) -> set of leaf names the template has there
    leaves_at: Dict[Tuple[str, ...], set] = {}
    for path in flat_t:
        leaves_at.setdefault(path[:-1], set()).add(path[-1])

    out: Dict[Tuple[str, ...], Any] = {}
    unexpected: list[str] = []
    misshaped: list[str] = []
    for raw_key, value in state_dict.items():
        key = key_map(raw_key) if key_map is not None else raw_key
        if key is None or any(r.fullmatch(key) for r in ignore_res):
            continue
        mpath = torch_key_to_flax_path(key)
        mod, leaf = mpath[:-1], mpath[-1]
        have = leaves_at.get(mod, set())
        if leaf == "weight":
            cands = [lf for lf in _WEIGHT_LEAVES if lf in have]
            leaf = cands[0] if cands else "kernel"
        path = mod + (leaf,)
        if path not in flat_t:
            unexpected.append(raw_key)
            continue
        if path in out:
            raise WeightsError(f"two torch keys map to flax path {'/'.join(path)}{where} (one is {raw_key!r})")
        arr = value.detach().cpu().numpy() if hasattr(value, "detach") else np.asarray(value)
        want = tuple(flat_t[path].shape)
        arr = _to_layout(arr, leaf, want)
        if tuple(arr.shape) != want:
            misshaped.append(f"{raw_key}: file has {tuple(np.shape(value))}, model wants {want} "
                             f"(flax {'/'.join(path)})")
            continue
        out[path] = arr
    missing = [flax_path_to_torch_key(p) for p in flat_t if p not in out]
    problems = []
    for name, items in (("mis-shaped", misshaped), ("missing", missing), ("unexpected", unexpected)):
        if items:
            shown = "; ".join(items[:_MAX_LISTED]) + (f"; ... ({len(items) - _MAX_LISTED} more)"
                                                     if len(items) > _MAX_LISTED else "")
            problems.append(f"{len(items)} {name} key(s): {shown}")
    if problems:
        raise WeightsError(f"weights{where} do not fit the model: " + " | ".join(problems))

    # Cast on the host (numpy rounds to nearest even, as XLA's convert does) and transfer with
    # device_put: ``jnp.asarray`` would compile a program per parameter shape (and dtype pair).
    def cast(path, arr):
        dt = jnp.dtype(dtype if dtype is not None else flat_t[path].dtype)
        if np.issubdtype(arr.dtype, np.floating) or arr.dtype == jnp.bfloat16:
            arr = arr.astype(dt, copy=False)
        return jax.device_put(arr)

    return unflatten_params({p: cast(p, out[p]) for p in flat_t})


def flax_to_torch(params: Mapping, template_state_dict: Optional[Mapping[str, Any]] = None) -> Dict[str, np.ndarray]:
    """Flax params -> torch-layout numpy state dict (inverse of :func:`torch_to_flax`).

    Without ``template_state_dict`` a 2-D kernel is taken to be a linear layer; pass the torch
    state dict (or anything with ``.shape`` per key) to restore 1x1 convs stored as Dense.
    """
    out: Dict[str, np.ndarray] = {}
    for path, leaf in flatten_params(params).items():
        arr = np.asarray(jax.device_get(leaf))
        key = flax_path_to_torch_key(path)
        if path[-1] == "kernel":
            if arr.ndim == 4:
                arr = np.transpose(arr, (3, 2, 0, 1))
            elif arr.ndim == 2:
                arr = arr.T
            elif arr.ndim == 3:
                arr = np.transpose(arr, (2, 1, 0))
        if template_state_dict is not None and key in template_state_dict:
            arr = arr.reshape(tuple(template_state_dict[key].shape))
        out[key] = np.ascontiguousarray(arr)
    return out
