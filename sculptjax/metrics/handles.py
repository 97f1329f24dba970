"""Which network a metric runs: a loaded ``(module, params)`` pair, a folder path or a repo id.

``resolve(model, kind)`` returns a :class:`MetricModel` (module, params, preprocessing spec). A
pair of the wrong kind (a CLIP model passed to ``dino_score``) raises ConfigError; folders of the
wrong model type raise WeightsError from the loaders (checked via ``config.json`` model_type).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sculptjax.errors import ConfigError
from sculptjax.metrics.preprocess import CLIP_SPEC, DINO_SPEC, PreprocessSpec, dpt_spec
from sculptjax.precision import floating_dtype

__all__ = ["MetricModel", "resolve", "DEFAULT_REPOS", "embed_batch", "depth_batch"]

DEFAULT_REPOS = {"dino": "facebook/dino-vits16", "clip": "openai/clip-vit-base-patch32",
                 "midas": "Intel/dpt-hybrid-midas"}


class MetricModel(NamedTuple):
    """A network ready for a metric: Flax module, its params, and how its inputs are prepared."""

    module: Any
    params: Any
    spec: PreprocessSpec
    kind: str


def _classes():
    from sculptjax.models.clip_vision import CLIPVisionModelWithProjection
    from sculptjax.models.dpt import DPTForDepthEstimation
    from sculptjax.models.vit import ViTModel

    return {"dino": ViTModel, "clip": CLIPVisionModelWithProjection, "midas": DPTForDepthEstimation}


def _spec(kind: str, module, background: str) -> PreprocessSpec:
    import dataclasses

    if kind == "dino":  # DreamBooth's 256 -> 224 protocol, scaled to the model's input size
        s = module.cfg.image_size
        spec = dataclasses.replace(DINO_SPEC, size=int(round(s * 256 / 224)), crop=(s, s))
    elif kind == "clip":
        s = module.cfg.image_size
        spec = dataclasses.replace(CLIP_SPEC, size=s, crop=(s, s))
    else:
        spec = dpt_spec(module.cfg.image_size)
    return dataclasses.replace(spec, background=background)


def resolve(model, kind: str, background: str = "white", allow_pickle: bool = False,
            precision="fp32") -> MetricModel:
    """``model``: None (the default repo id in the local HF cache), a path / repo id, a
    ``(module, params)`` pair from the loaders, or a MetricModel. ``kind``: 'dino', 'clip', 'midas'.
    ``allow_pickle`` lets the loader read a ``pytorch_model.bin`` when a folder has no safetensors.
    ``precision`` ('fp32' by default, so that scores stay comparable across machines; see
    ``sculptjax.precision``): the dtype a folder or repo id is loaded in; the network then computes
    in its parameters' dtype and its outputs come back float32."""
    from sculptjax.models import load_clip_vision, load_dino, load_midas

    loaders = {"dino": load_dino, "clip": load_clip_vision, "midas": load_midas}
    if kind not in loaders:
        raise ConfigError(f"unknown metric model kind {kind!r}")
    if isinstance(model, MetricModel):
        module, params = model.module, model.params
    elif model is None or isinstance(model, (str, Path)):
        module, params = loaders[kind](DEFAULT_REPOS[kind] if model is None else model, allow_pickle=allow_pickle,
                                       dtype=precision)
    elif isinstance(model, tuple) and len(model) == 2:
        module, params = model
    else:
        raise ConfigError(f"a {kind} model must be a (module, params) pair or a folder path; "
                          f"got {type(model).__name__}")
    want = _classes()[kind]
    if not isinstance(module, want):
        raise ConfigError(f"the {kind} metric needs a {want.__name__} (see sculptjax.models.load_"
                          f"{ {'dino': 'dino', 'clip': 'clip_vision', 'midas': 'midas'}[kind]}); "
                          f"got a {type(module).__name__}")
    return MetricModel(module, params, _spec(kind, module, background), kind)


@partial(jax.jit, static_argnums=(0,))
def _dino_embed(module, params, x):
    return module.apply({"params": params}, x)[:, 0]


@partial(jax.jit, static_argnums=(0,))
def _clip_embed(module, params, x):
    return module.apply({"params": params}, x)[0]


@partial(jax.jit, static_argnums=(0,))
def _depth(module, params, x):
    return module.apply({"params": params}, x)


def _chunked(fn, m: MetricModel, x: jax.Array, batch_size: int) -> np.ndarray:
    """Run ``fn`` over ``x`` in chunks of ``batch_size``, padding the last so one shape compiles."""
    n = x.shape[0]
    outs = []
    for i in range(0, n, batch_size):
        xb = x[i:i + batch_size]
        k = xb.shape[0]
        if k < batch_size and n > batch_size:
            xb = jnp.concatenate([xb, jnp.zeros((batch_size - k,) + xb.shape[1:], xb.dtype)])
        xb = xb.astype(floating_dtype(m.params))  # the network computes in its parameters' dtype
        outs.append(np.asarray(fn(m.module, m.params, xb), np.float32)[:k])
    return np.concatenate(outs)


def embed_batch(m: MetricModel, x: jax.Array, batch_size: int = 16) -> np.ndarray:
    """Preprocessed images (N, h, w, 3) -> image embeddings (N, D): DINO CLS or CLIP projection."""
    return _chunked(_dino_embed if m.kind == "dino" else _clip_embed, m, x, batch_size)


def depth_batch(m: MetricModel, x: jax.Array, batch_size: int = 8) -> np.ndarray:
    """Preprocessed images (N, S, S, 3) -> MiDaS relative inverse depth (N, S, S)."""
    return _chunked(_depth, m, x, batch_size)
