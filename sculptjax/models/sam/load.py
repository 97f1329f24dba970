"""``load_sam``: a transformers ``SamModel`` folder -> (module, params, processor config).

The folder is ``config.json`` (model_type 'sam') + ``model.safetensors`` (or shards) as
``SamModel.save_pretrained`` writes it, with the processor's ``preprocessor_config.json`` (or the
transformers-5 ``processor_config.json``) beside it; a repo id (``facebook/sam-vit-base``) is
looked up in the local Hugging Face cache. Keys go through the strict shared converter: a
missing, unexpected or mis-shaped key fails, naming it.
"""

from __future__ import annotations

import re
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp

from sculptjax.models.convert import init_template, torch_to_flax
from sculptjax.models.sam.config import SamConfig
from sculptjax.models.sam.model import SamModel
from sculptjax.models.sam.processing import SamProcessorConfig
from sculptjax.models.vision_loading import load_hf_folder
from sculptjax.precision import param_dtype_of

__all__ = ["Sam", "load_sam", "sam_key_to_disk", "SAM_REPO_IDS"]

# the checkpoints users load, largest first (a found folder of any of them is used by default)
SAM_REPO_IDS = ("facebook/sam-vit-huge", "facebook/sam-vit-large", "facebook/sam-vit-base")


class Sam(NamedTuple):
    """A loaded SAM: the Flax module, its params and the processor's pre/post-processing config."""

    module: SamModel
    params: dict
    processor: SamProcessorConfig


def sam_key_to_disk(key: str) -> Optional[str]:
    """Normalise a SAM state-dict key to the names our tree mirrors (None drops it).

    Drops the tied copy ``prompt_encoder.shared_embedding.positional_embedding`` (the same tensor
    as ``shared_image_embedding.positional_embedding``; older files store both), strips a leading
    ``sam.`` / ``model.`` wrapper and accepts a ``SamVisionModel``-style ``vision_model.`` prefix.
    """
    key = re.sub(r"^(?:sam|model)\.", "", key)
    key = re.sub(r"^vision_model\.", "vision_encoder.", key)
    if key.startswith("prompt_encoder.shared_embedding."):
        return None
    return key


def _template(module: SamModel, cfg: SamConfig):
    s, m = cfg.vision.image_size, 4 * cfg.prompt.embedding_size
    f32 = jnp.float32
    args = (jax.ShapeDtypeStruct((1, s, s, cfg.vision.num_channels), f32),
            jax.ShapeDtypeStruct((1, 1, 2), f32), jax.ShapeDtypeStruct((1, 1), jnp.int32),
            jax.ShapeDtypeStruct((1, 4), f32), jax.ShapeDtypeStruct((1, m, m), f32))
    return init_template(module, *args)


def load_sam(path="facebook/sam-vit-base", *, dtype=jnp.float32, allow_pickle: bool = False,
             variant: Optional[str] = None) -> Sam:
    """Load a transformers ``SamModel`` folder (or cached repo id) -> :class:`Sam`, params in ``dtype``
    (a dtype or a ``sculptjax.precision`` name / ``Precision``: its ``param_dtype``). The image
    encoder computes in that dtype (``embed_image`` casts the pixels to it); the prompt encoder
    and the mask decoder run in float32 (``predict_masks`` widens their weights).

    Raises MissingWeightsError (nothing there: shows the expected layout and the repo id),
    WeightsError (another model type, or keys that do not fit, named) or ConfigError (a config
    whose sizes disagree). ``allow_pickle``: also read ``pytorch_model.bin`` when there is no
    safetensors file; ``variant='fp16'`` reads ``model.fp16.safetensors``.
    """
    cfg_dict, sd, where = load_hf_folder(path, "facebook/sam-vit-base", ("sam",), "SamModel",
                                         allow_pickle=allow_pickle, variant=variant)
    cfg = SamConfig.from_dict(cfg_dict)
    module = SamModel(cfg)
    dtype = param_dtype_of(dtype)
    params = torch_to_flax(sd, _template(module, cfg), file=where, key_map=sam_key_to_disk, dtype=dtype)
    return Sam(module, params, SamProcessorConfig.from_folder(where, cfg.vision.image_size))
