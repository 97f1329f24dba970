"""Reading transformers model folders for the vision models (ViT/DINO, CLIP vision, DPT/MiDaS).

A folder is ``config.json`` + ``model.safetensors`` (or shards listed in
``model.safetensors.index.json``), found by path or by repo id in the local Hugging Face cache.
Weights are never downloaded. The config's ``model_type`` is checked so that, e.g., a CLIP folder
given as DINO fails with a clear message instead of a list of missing keys.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Dict, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from sculptjax.errors import MissingWeightsError, WeightsError
from sculptjax.io.config_json import read_config_json
from sculptjax.io.weights import find_safetensors, load_safetensors, load_weights, resolve_model_dir
from sculptjax.models.convert import init_template, torch_to_flax

__all__ = ["load_hf_folder", "convert_state_dict", "expected_layout"]


def expected_layout(repo_id: str, class_name: str) -> str:
    """The message part that shows where a model's weights must be put."""
    return (f"expected a transformers {class_name} folder:\n"
            f"  <folder>/config.json\n  <folder>/model.safetensors (or model-0000x-of-0000y.safetensors + "
            f"model.safetensors.index.json)\n"
            f"either pass its path, or place the Hugging Face repo {repo_id!r} in the local cache "
            f"(~/.cache/huggingface/hub/models--{repo_id.replace('/', '--')}/snapshots/<rev>/); "
            f"sculptjax never downloads weights (on a machine with network: `huggingface-cli download {repo_id}`)")


def load_hf_folder(path, repo_id: str, model_types: Sequence[str], class_name: str, *,
                   allow_pickle: bool = False,
                   variant: Optional[str] = None) -> Tuple[dict, Dict[str, np.ndarray], str]:
    """Resolve ``path`` (folder or cached repo id) -> ``(config dict, state dict, folder name)``.

    ``variant`` ('fp16', ...) reads ``model.<variant>.safetensors`` (or its sharded index), as
    transformers' ``save_pretrained(variant=...)`` writes it; without one, a folder holding only
    ``model.fp16.safetensors`` is read too.

    Raises MissingWeightsError with the expected layout and ``repo_id`` when nothing is there, and
    WeightsError when the folder's ``config.json`` names a model type not in ``model_types``.
    """
    try:
        folder = resolve_model_dir(str(path))
    except MissingWeightsError as e:
        raise MissingWeightsError(f"{e}\n{expected_layout(repo_id, class_name)}") from None
    if not folder.is_dir():
        raise MissingWeightsError(f"{folder} is not a folder\n{expected_layout(repo_id, class_name)}")
    cfg_path = folder / "config.json"
    if not cfg_path.is_file():
        raise MissingWeightsError(f"{folder} has no config.json\n{expected_layout(repo_id, class_name)}")
    cfg = read_config_json(cfg_path, f"{class_name} config")
    mt = cfg.get("model_type")
    if mt not in model_types:
        raise WeightsError(f"{folder} holds a {mt!r} model (config.json model_type) but a {class_name} "
                           f"(model_type {' or '.join(repr(t) for t in model_types)}, e.g. {repo_id}) "
                           f"was expected: check which folder you passed")
    return cfg, _read_state_dict(folder, repo_id, class_name, allow_pickle, variant), str(folder)


def _read_state_dict(folder: Path, repo_id: str, class_name: str, allow_pickle: bool,
                     variant: Optional[str] = None) -> Dict[str, np.ndarray]:
    for v in (variant,) if variant else (None, "fp16"):  # a folder shipping only fp16 files is read too
        found = find_safetensors(folder, "model", v)
        if found is not None:
            sd: Dict[str, np.ndarray] = {}
            for f in found[0]:
                sd.update(load_safetensors(f))
            return sd
    if variant:
        raise MissingWeightsError(f"{folder} has no model.{variant}.safetensors (nor a sharded index) for "
                                  f"variant={variant!r}")
    pickle = folder / "pytorch_model.bin"
    if pickle.is_file():
        if not allow_pickle:
            raise WeightsError(f"{folder} has only pytorch_model.bin (a pickle); convert it to "
                               "model.safetensors or pass allow_pickle=True if you trust it")
        return load_weights(pickle, allow_pickle=True)
    raise MissingWeightsError(f"{folder} has config.json but no model.safetensors\n"
                              f"{expected_layout(repo_id, class_name)}")


def convert_state_dict(module, state_dict, example_shape: Tuple[int, ...], where: str, *,
                       key_map: Optional[Callable[[str], Optional[str]]] = None,
                       ignore: Sequence[str] = (), dtype=jnp.float32, method=None):
    """Params for ``module`` from a torch state dict, via the strict shared converter."""
    from sculptjax.precision import param_dtype_of

    dtype = param_dtype_of(dtype)
    x = jax.ShapeDtypeStruct(example_shape, jnp.float32)
    template = init_template(module, x, method=method)
    return torch_to_flax(state_dict, template, file=where, key_map=key_map, ignore=ignore, dtype=dtype)
