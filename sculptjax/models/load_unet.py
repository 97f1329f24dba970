"""Loaders for diffusers UNet / ControlNet folders (``config.json`` + safetensors).

``path`` is a component folder, a pipeline folder (its ``unet/`` or ``controlnet/`` is used), or a
repo id in the local Hugging Face cache (offline only). Safetensors only unless
``allow_pickle=True``; fp16 / bf16 files load into the requested ``dtype``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, Optional, Tuple

import jax
import jax.numpy as jnp

from sculptjax.errors import MissingWeightsError, WeightsError
from sculptjax.io.config_json import read_config_json
from sculptjax.io.weights import find_safetensors, load_weights, resolve_model_dir
from sculptjax.models.convert import init_template, torch_to_flax
from sculptjax.models.unet import UNet2DCondition
from sculptjax.models.unet_config import UNetConfig
from sculptjax.precision import param_dtype_of

__all__ = ["find_component_dir", "read_diffusers_weights", "load_unet", "load_controlnet", "unet_from_config"]

_NAMES = ("diffusion_pytorch_model", "model")


def find_component_dir(path_or_repo_id, subfolder: str) -> Path:
    """The folder holding ``config.json``: ``path`` itself, or its ``subfolder``."""
    p = resolve_model_dir(str(path_or_repo_id))
    if (p / "config.json").is_file():
        return p
    if (p / subfolder / "config.json").is_file():
        return p / subfolder
    raise MissingWeightsError(f"{p} has no config.json (nor {subfolder}/config.json): not a diffusers "
                              f"{subfolder} folder")


def read_diffusers_weights(folder: Path, *, variant: Optional[str] = None,
                           allow_pickle: bool = False) -> Tuple[Dict[str, Any], str]:
    """All tensors of a diffusers component folder (single or sharded safetensors). -> (state, file).

    ``variant`` ('fp16') reads the files ``save_pretrained(variant=...)`` writes
    (``sculptjax.io.find_safetensors``); without one, fp16 files are read where they are the only ones.
    """
    folder = Path(folder)
    for v in (variant,) if variant else (None, "fp16"):  # a folder shipping only fp16 files is read too
        for stem in _NAMES:
            found = find_safetensors(folder, stem, v)
            if found is not None:
                files, where = found
                sd: Dict[str, Any] = {}
                for f in files:
                    sd.update(load_weights(f))
                return sd, str(where)
    pickles = sorted(folder.glob("*.bin")) + sorted(folder.glob("*.ckpt"))
    if pickles:
        if not allow_pickle:
            raise WeightsError(f"{folder} holds only pickle weights ({pickles[0].name}); pickles can run code. "
                               "Convert to safetensors, or pass allow_pickle=True if you trust the file")
        return load_weights(pickles[0], allow_pickle=True), str(pickles[0])
    name = f"{_NAMES[0]}.{variant}.safetensors" if variant else f"{_NAMES[0]}.safetensors"
    raise MissingWeightsError(f"{folder} has no {name} (nor a sharded index)")


def unet_from_config(config: Dict[str, Any] | UNetConfig, dtype=jnp.float32, remat: bool = False) -> UNet2DCondition:
    """A UNet module from a diffusers config dict (no weights)."""
    cfg = config if isinstance(config, UNetConfig) else UNetConfig.from_dict(config)
    return UNet2DCondition(cfg, dtype=dtype, remat=remat)


def _template(module, init_args, init_kwargs):
    return init_template(module, *init_args, **init_kwargs)


def load_unet(path, dtype=jnp.float32, *, variant: Optional[str] = None, allow_pickle: bool = False,
              remat: bool = False) -> Tuple[UNet2DCondition, Dict[str, Any]]:
    """Load a diffusers ``UNet2DConditionModel`` folder. -> (module, params) with params in ``dtype``."""
    dtype = param_dtype_of(dtype)
    folder = find_component_dir(path, "unet")
    cfg = UNetConfig.from_file(folder / "config.json")
    module = UNet2DCondition(cfg, dtype=dtype, remat=remat)
    # shapes only: the template needs no input values (and computing zeros compiles programs)
    x, t, ctx, added = jax.eval_shape(lambda: module.example_inputs((1, 8, 8)))
    template = _template(module, (x, t, ctx), {"added_cond": added})
    sd, file = read_diffusers_weights(folder, variant=variant, allow_pickle=allow_pickle)
    return module, torch_to_flax(sd, template, file=file, dtype=dtype)


def load_controlnet(path, dtype=jnp.float32, *, variant: Optional[str] = None, allow_pickle: bool = False):
    """Load a diffusers ``ControlNetModel`` folder. -> (module, params)."""
    from sculptjax.models.controlnet import ControlNet

    dtype = param_dtype_of(dtype)
    folder = find_component_dir(path, "controlnet")
    cfg_path = folder / "config.json"
    cfg = UNetConfig.from_dict(read_config_json(cfg_path, "ControlNet config"), source=str(cfg_path),
                               controlnet=True)
    module = ControlNet(cfg, dtype=dtype)
    args, kwargs = jax.eval_shape(lambda: module.example_inputs((1, 8, 8)))
    template = _template(module, args, kwargs)
    sd, file = read_diffusers_weights(folder, variant=variant, allow_pickle=allow_pickle)
    return module, torch_to_flax(sd, template, file=file, dtype=dtype)
