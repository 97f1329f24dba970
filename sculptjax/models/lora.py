"""LoRA (Hu et al. 2021) as a separate parameter tree, merged functionally into Flax params.

Notation: a linear layer y = x K + b with flax kernel K (in, out) = W^T gets
  K' = K + g * s * (D U),   D = A^T (in, r) "down",  U = B^T (r, out) "up",  s = alpha / r
(PEFT's W' = W + s B A), g a global traced multiplier (diffusers' ``lora_scale``). A conv kernel
(kh, kw, in, out) gets D (kh, kw, in, r) and U (r, out) contracted over r (PEFT's Conv2d LoRA).

:class:`LoRA` holds ``weights`` {flax path 'a/b/to_q': {'down', 'up'}} (what an optimizer trains)
and ``scales`` {same path: s} (fixed). Files: the diffusers / PEFT safetensors that
``train_dreambooth_lora_sdxl.py`` writes (``unet.<module>.lora.down.weight`` or ``.lora_A.weight``,
``text_encoder.<module>.lora_linear_layer.down.weight``, the older ``processor.to_q_lora`` form),
with alphas from the ``lora_adapter_metadata`` safetensors metadata (``r``, ``lora_alpha``,
``rank_pattern``, ``alpha_pattern``, ``use_rslora``) or ``.alpha`` keys, else alpha = r (scale 1),
exactly the rules diffusers uses to load them.
"""

from __future__ import annotations

import json
import re
import struct
from pathlib import Path
from typing import Dict, Iterable, Mapping, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct as fstruct

from sculptjax.errors import WeightsError
from sculptjax.models.convert import flatten_params, flax_path_to_torch_key, torch_key_to_flax_path, unflatten_params

__all__ = ["LoRA", "init_lora", "merge_lora", "load_lora", "lora_state_dict", "save_lora"]

ATTENTION_TARGETS = ("to_q", "to_k", "to_v", "to_out_0")
_DOWN = re.compile(r"(.+?)\.(?:lora_A(?:\.default)?|lora\.down|lora_linear_layer\.down|lora_down)\.weight")
_UP = re.compile(r"(.+?)\.(?:lora_B(?:\.default)?|lora\.up|lora_linear_layer\.up|lora_up)\.weight")
_ALPHA = re.compile(r"(.+?)\.alpha")
_OLD = {"to_q_lora": "to_q", "to_k_lora": "to_k", "to_v_lora": "to_v", "to_out_lora": "to_out.0"}


@fstruct.dataclass
class LoRA:
    """LoRA adapters of one network. ``weights``: {path: {'down', 'up'}}; ``scales``: {path: alpha / r}."""

    weights: Dict[str, Dict[str, jax.Array]]
    scales: Dict[str, jax.Array]


def _kernel_paths(params) -> Dict[str, Tuple[int, ...]]:
    return {"/".join(p[:-1]): tuple(v.shape) for p, v in flatten_params(params).items() if p[-1] == "kernel"}


def init_lora(key, params, rank: int = 4, alpha: Optional[float] = None,
              targets: Sequence[str] = ATTENTION_TARGETS, dtype=jnp.float32) -> LoRA:
    """Fresh adapters on every kernel whose module name is in ``targets`` (PEFT's init: the down
    matrix Kaiming-uniform(a=sqrt(5)), the up matrix zeros, so the merged model starts unchanged).

    ``alpha`` defaults to ``rank`` (scale 1).
    """
    alpha = float(rank if alpha is None else alpha)
    weights, scales = {}, {}
    shapes = _kernel_paths(params)
    kp = sorted(p for p in shapes if p.rsplit("/", 1)[-1] in targets)
    if not kp:
        raise WeightsError(f"init_lora: no kernel named one of {tuple(targets)} in the params")
    # one draw for every down matrix, cut into them: a draw per adapter is a random-number
    # program per adapter (a loop each, compiled into every training program that initialises)
    fan_ins = [int(np.prod(shapes[p][:-1])) for p in kp]
    u = jax.random.uniform(key, (sum(fan_ins) * rank,), jnp.float32, -1.0, 1.0)
    start = 0
    for path, fan_in in zip(kp, fan_ins):
        shape = shapes[path]
        bound = np.float32(1.0 / np.sqrt(fan_in))  # kaiming_uniform(a=sqrt(5)) of torch's Linear
        down = (u[start:start + fan_in * rank] * bound).reshape(shape[:-1] + (rank,)).astype(dtype)
        start += fan_in * rank
        weights[path] = {"down": down, "up": jnp.zeros((rank, shape[-1]), dtype)}
        scales[path] = jnp.asarray(alpha / rank, jnp.float32)
    return LoRA(weights, scales)


def merge_lora(params, lora: LoRA, scale=1.0):
    """params with K += scale * s * D U at every adapted kernel (pure; differentiable in both trees)."""
    flat = flatten_params(params)
    g = jnp.asarray(scale, jnp.float32)
    for path, w in lora.weights.items():
        kpath = tuple(path.split("/")) + ("kernel",)
        if kpath not in flat:
            raise WeightsError(f"merge_lora: the params have no kernel at {path}")
        k = flat[kpath]
        s = (g * lora.scales[path]).astype(jnp.float32)
        delta = jnp.tensordot(w["down"].astype(jnp.float32), w["up"].astype(jnp.float32), axes=1) * s
        if delta.shape != k.shape:
            raise WeightsError(f"merge_lora: adapter at {path} gives {delta.shape}, kernel is {k.shape}")
        flat[kpath] = (k.astype(jnp.float32) + delta).astype(k.dtype)
    return unflatten_params(flat)


def _read_with_metadata(path: Path):
    from sculptjax.io.weights import load_safetensors

    if path.suffix != ".safetensors":
        raise WeightsError(f"{path}: LoRA files are read as safetensors only")
    sd = load_safetensors(path)
    with open(path, "rb") as fh:
        (n,) = struct.unpack("<Q", fh.read(8))
        meta = json.loads(fh.read(n)).get("__metadata__", {}) or {}
    lmeta = meta.get("lora_adapter_metadata")
    return sd, (json.loads(lmeta) if lmeta else None)


def _pattern_value(module: str, pattern: Mapping[str, float], default):
    """PEFT's rank/alpha pattern lookup: the first key k with module matching ``(.*\\.)?k$``."""
    for k, v in (pattern or {}).items():
        if re.fullmatch(rf"(.*\.)?{k}", module) or module == k:
            return v
    return default


def _normalise(key: str) -> str:
    key = key.replace(".processor.", ".")
    for old, new in _OLD.items():
        key = key.replace(f".{old}.", f".{new}.lora.")
    return key


def _adapters_by_component(path: Path, sd: Mapping[str, np.ndarray], skip: set):
    """Group a LoRA file's tensors: ({component: {module: {'down'|'up': array}}}, {component:
    {module: alpha}}); raises WeightsError for formats and keys this loader does not read."""
    comps: Dict[str, Dict[str, Dict[str, np.ndarray]]] = {}
    alphas: Dict[str, Dict[str, float]] = {}
    for raw, arr in sd.items():
        if raw.startswith(("lora_unet_", "lora_te")):
            raise WeightsError(f"{path}: {raw!r} is a kohya-format key; convert the file with diffusers "
                               "(pipe.load_lora_weights + save_lora_weights) first")
        if "lora_magnitude_vector" in raw or raw.endswith(".bias"):
            raise WeightsError(f"{path}: {raw!r}: DoRA / LoRA biases are not supported")
        comp, _, rest = raw.partition(".")
        if comp not in ("unet", "text_encoder", "text_encoder_2"):
            comp, rest = "unet", raw  # bare keys: a UNet adapter (PEFT's save_pretrained layout)
        if comp in skip:
            continue
        rest = _normalise(rest)
        for rx, role in ((_DOWN, "down"), (_UP, "up")):
            m = rx.fullmatch(rest)
            if m:
                comps.setdefault(comp, {}).setdefault(m.group(1), {})[role] = arr
                break
        else:
            m = _ALPHA.fullmatch(rest)
            if not m:
                raise WeightsError(f"{path}: {raw!r} is not a LoRA key this loader knows")
            alphas.setdefault(comp, {})[m.group(1)] = float(np.asarray(arr, np.float64).reshape(-1)[0])
    return comps, alphas


def _adapter_kernels(path: Path, comp: str, mod: str, ab: Mapping[str, np.ndarray], kshape: Mapping[str, tuple]):
    """(flax path of the adapted kernel, down, up in flax layout, rank) of adapter ``comp.mod``,
    checked against the network's kernel shapes ``kshape``."""
    cands = [mod, mod.removeprefix("text_model."), "text_model." + mod]
    fp = next(("/".join(torch_key_to_flax_path(c + ".weight")[:-1]) for c in cands
               if "/".join(torch_key_to_flax_path(c + ".weight")[:-1]) in kshape), None)
    if fp is None:
        raise WeightsError(f"{path}: adapter {comp}.{mod} targets a module this {comp} does not have")
    a, b = np.asarray(ab["down"], np.float32), np.asarray(ab["up"], np.float32)
    r = a.shape[0]
    want = kshape[fp]
    if a.ndim == 2 and b.ndim == 2:
        down, up = a.T, b.T
    elif a.ndim == 4 and b.ndim == 4:
        down, up = np.transpose(a, (2, 3, 1, 0)), b[:, :, 0, 0].T
    else:
        raise WeightsError(f"{path}: adapter {comp}.{mod} has down {a.shape} / up {b.shape}")
    if len(want) == 2 and down.ndim == 4 and down.shape[:2] == (1, 1):
        down = down[0, 0]
    if len(want) == 4 and down.ndim == 2 and want[:2] == (1, 1):
        down = down[None, None]
    if down.shape[:-1] + up.shape[1:] != want or up.shape[0] != r:
        raise WeightsError(f"{path}: adapter {comp}.{mod} (down {a.shape}, up {b.shape}) does not fit "
                           f"the kernel {want} at {fp}")
    return fp, down, up, r


def load_lora(path, templates: Mapping[str, Mapping], *, skip: Iterable[str] = ()) -> Dict[str, LoRA]:
    """Read a diffusers/PEFT LoRA safetensors file into one :class:`LoRA` per component.

    Args:
      path: the ``.safetensors`` file (or a folder holding ``pytorch_lora_weights.safetensors``).
      templates: component prefix (``'unet'``, ``'text_encoder'``, ``'text_encoder_2'``) -> that
        network's Flax params (arrays or ShapeDtypeStructs), used to place and check every adapter.
      skip: component prefixes present in the file to ignore on purpose.

    Raises:
      WeightsError naming the key and the file for unknown formats (kohya, DoRA, LoRA biases),
      adapters on modules the network lacks, wrong shapes and components not in ``templates``.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "pytorch_lora_weights.safetensors"
    if not path.is_file():
        raise WeightsError(f"LoRA file {path} does not exist")
    sd, meta = _read_with_metadata(path)
    comps, alphas = _adapters_by_component(path, sd, set(skip))
    out: Dict[str, LoRA] = {}
    for comp, mods in comps.items():
        if comp not in templates:
            raise WeightsError(f"{path} holds LoRA adapters for {comp!r}; pass its params in templates "
                               f"or skip={{'{comp}'}}")
        kshape = _kernel_paths(templates[comp])
        cmeta = {k[len(comp) + 1:]: v for k, v in (meta or {}).items() if k.startswith(comp + ".")} if meta else None
        weights, scales = {}, {}
        for mod, ab in mods.items():
            if set(ab) != {"down", "up"}:
                raise WeightsError(f"{path}: adapter {comp}.{mod} lacks its {'up' if 'down' in ab else 'down'} matrix")
            fp, down, up, r = _adapter_kernels(path, comp, mod, ab, kshape)
            if cmeta:
                rank = _pattern_value(mod, cmeta.get("rank_pattern"), cmeta.get("r", r))
                alpha = _pattern_value(mod, cmeta.get("alpha_pattern"), cmeta.get("lora_alpha", rank))
                s = alpha / np.sqrt(rank) if cmeta.get("use_rslora") else alpha / rank
            else:
                alpha = alphas.get(comp, {}).get(mod, r)
                s = alpha / r
            weights[fp] = {"down": jnp.asarray(down), "up": jnp.asarray(up)}
            scales[fp] = jnp.asarray(s, jnp.float32)
        out[comp] = LoRA(weights, scales)
    if not out:
        raise WeightsError(f"{path} holds no LoRA adapters")
    return out


def lora_state_dict(lora: LoRA, prefix: str = "unet") -> Tuple[Dict[str, np.ndarray], Dict]:
    """diffusers-format tensors (``{prefix}.<module>.lora_A/B.weight``) and the adapter metadata."""
    sd, ranks, alphas = {}, {}, {}
    for path, w in lora.weights.items():
        mod = flax_path_to_torch_key(tuple(path.split("/")) + ("kernel",))[: -len(".weight")]
        down, up = np.asarray(w["down"], np.float32), np.asarray(w["up"], np.float32)
        a = down.T if down.ndim == 2 else np.transpose(down, (3, 2, 0, 1))
        b = up.T if down.ndim == 2 else up.T[:, :, None, None]
        sd[f"{prefix}.{mod}.lora_A.weight"] = np.ascontiguousarray(a)
        sd[f"{prefix}.{mod}.lora_B.weight"] = np.ascontiguousarray(b)
        r = down.shape[-1]
        ranks[mod], alphas[mod] = r, float(lora.scales[path]) * r
    r0 = max(set(ranks.values()), key=list(ranks.values()).count)
    a0 = max(set(alphas.values()), key=list(alphas.values()).count)
    meta = {"r": r0, "lora_alpha": a0, "target_modules": sorted({m.rsplit(".", 1)[-1] if not m.endswith(".0") else
                                                                 m.rsplit(".", 2)[-2] + ".0" for m in ranks}),
            "rank_pattern": {m: v for m, v in ranks.items() if v != r0},
            "alpha_pattern": {m: v for m, v in alphas.items() if v != a0}}
    return sd, meta


def save_lora(path, loras: Mapping[str, LoRA]) -> None:
    """Write adapters (component prefix -> LoRA) as one safetensors file diffusers' ``load_lora_weights`` reads."""
    from sculptjax.io.weights import save_safetensors

    tensors, meta = {}, {}
    for prefix, lora in loras.items():
        sd, m = lora_state_dict(lora, prefix)
        tensors.update(sd)
        meta.update({f"{prefix}.{k}": v for k, v in m.items()})
    save_safetensors(path, tensors, metadata={"format": "pt", "lora_adapter_metadata": json.dumps(meta, sort_keys=True)})
