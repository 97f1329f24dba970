"""The models of the enhancement stage: where their folders are, loading them, the one-shot LoRA.

``--weights DIR`` (CLI) and ``enhance.weights`` (pipeline) name a folder holding the diffusers
folders of ``SDXL_FOLDERS``, named as their Hugging Face repos. Weights are never downloaded.

Loaded weights are kept in host memory (numpy trees): the enhancement places each network on the
device only while its step runs (``enhance_images``), so the device holds the text encoders, the
VAE, the base UNet with the ControlNet, or the refiner, never all of them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict, NamedTuple, Optional

import numpy as np

from sculptjax.errors import MissingWeightsError

__all__ = ["SDXL_FOLDERS", "EnhanceWeights", "EnhanceCache", "find_enhance_weights", "load_enhance_weights",
           "train_photo_lora", "host_resident", "encoders_on_device"]

SDXL_FOLDERS = {
    "base": ("stable-diffusion-xl-base-1.0", "stabilityai/stable-diffusion-xl-base-1.0", "SDXL base pipeline"),
    "controlnet": ("controlnet-depth-sdxl-1.0", "diffusers/controlnet-depth-sdxl-1.0", "depth ControlNet"),
    "refiner": ("stable-diffusion-xl-refiner-1.0", "stabilityai/stable-diffusion-xl-refiner-1.0", "SDXL refiner"),
}
"""Sub-folders of the weights folder: key -> (folder name, Hugging Face repo, what it is)."""


class EnhanceWeights(NamedTuple):
    """The loaded models: the base ``Pipeline``, the ControlNet ``Component`` and the refiner
    ``Pipeline`` (None where the config does not use them)."""

    base: object
    controlnet: Optional[object]
    refiner: Optional[object]


def find_enhance_weights(weights, cfg) -> Dict[str, Path]:
    """The model folders ``cfg`` (an EnhanceConfig) needs under ``weights``: {key: folder}.

    Raises MissingWeightsError naming every missing folder and how to fetch it, before any loading.
    """
    need = ["base"] + (["controlnet"] if cfg.use_depth_control else []) + (["refiner"] if cfg.use_refiner else [])
    root = Path(weights) if weights else None
    found, missing = {}, []
    for k in need:
        sub, repo, what = SDXL_FOLDERS[k]
        d = root / sub if root else None
        if d is not None and d.is_dir():
            found[k] = d
        else:
            missing.append(f"{sub}/ ({what}; `huggingface-cli download {repo} --local-dir DIR/{sub}`)")
    if missing:
        where = f"--weights {root}" if root else "no --weights folder was given; it"
        raise MissingWeightsError(f"sculptjax enhance needs model folders that are not here: {where} must hold "
                                  + "; ".join(missing) + ". Weights are never downloaded; set use_refiner=false / "
                                  "use_depth_control=false to run without those")
    return found


def load_enhance_weights(found: Dict[str, Path], precision="fp32", host: bool = True) -> EnhanceWeights:
    """Load the folders ``find_enhance_weights`` returned, in ``precision`` (``sculptjax.precision``;
    the VAEs by ``load_pipeline``'s rule: float32 under fp16); ``host``: keep the parameters in host
    memory (``host_resident``), each network loaded and moved there before the next is read."""
    from sculptjax.models.load_unet import load_controlnet
    from sculptjax.models.pipeline import Component, load_pipeline

    keep = host_resident if host else (lambda x: x)
    base = keep(load_pipeline(found["base"], precision))
    controlnet = keep(Component(*load_controlnet(found["controlnet"], precision))) if "controlnet" in found else None
    refiner = keep(load_pipeline(found["refiner"], precision)) if "refiner" in found else None
    return EnhanceWeights(base, controlnet, refiner)


def _host_component(c):
    import jax

    return None if c is None else c._replace(params=jax.device_get(c.params))


def host_resident(models):
    """A ``Pipeline`` or ``Component`` with its parameters copied to host memory (numpy trees); the
    device copies are released once nothing else holds them."""
    from sculptjax.models.pipeline import Pipeline

    if isinstance(models, Pipeline):
        return models._replace(**{k: _host_component(getattr(models, k))
                                  for k in ("unet", "vae", "text_encoder", "text_encoder_2", "controlnet")})
    return _host_component(models)


def encoders_on_device(pipe):
    """``pipe`` with its text encoders' parameters on the default device (a copy of host trees; the
    arrays themselves when they are there already), for the prompt encoding only."""
    import jax

    def place(c):
        return None if c is None else c._replace(params=jax.device_put(c.params))

    return pipe._replace(text_encoder=place(pipe.text_encoder), text_encoder_2=place(pipe.text_encoder_2))


class EnhanceCache:
    """Loaded enhancement models and their compiled programs, kept by the caller across runs.

    Pass one to ``sculpt(..., enhance_cache=...)`` (or ``sculpt_group``) for several runs in one
    process: each set of model folders is loaded once and each program (``make_enhance_fn``, one per
    ``program_settings`` and device count) built once, so a run with another traced knob
    (``tau_f``, ...), photo or seed neither reloads the weights nor recompiles. Folders are read
    when first asked for: make a new cache after changing their files. ``compiler_options``: the
    XLA compiler options of every program it builds (``make_enhance_fn``'s; default XLA's own).
    """

    def __init__(self, compiler_options: Optional[dict] = None):
        self._weights: Dict[tuple, EnhanceWeights] = {}
        self._fns: Dict[tuple, object] = {}
        self._compiler_options = compiler_options

    def weights(self, found: Dict[str, Path], precision="fp32") -> EnhanceWeights:
        """``load_enhance_weights(found, precision)``, loaded on the first call for these folders and precision."""
        key = self._folders(found) + (str(precision),)
        if key not in self._weights:
            self._weights[key] = load_enhance_weights(found, precision)
        return self._weights[key]

    def enhance_fn(self, found: Dict[str, Path], cfg, devices=None, precision="fp32"):
        """The ``EnhanceFn`` of the models in ``found`` (loaded in ``precision``) for ``cfg`` (an
        EnhanceConfig) on ``devices``."""
        import json

        from sculptjax.pipeline.enhance_fn import make_enhance_fn, program_settings

        key = (self._folders(found), json.dumps(program_settings(cfg), sort_keys=True, default=str), repr(devices),
               str(precision))
        if key not in self._fns:
            m = self.weights(found, precision)
            self._fns[key] = make_enhance_fn(m.base, cfg, controlnet=m.controlnet, refiner=m.refiner, devices=devices,
                                             compiler_options=self._compiler_options)
        return self._fns[key]

    @staticmethod
    def _folders(found: Dict[str, Path]) -> tuple:
        return tuple(sorted((k, str(Path(v).resolve())) for k, v in found.items()))


def train_photo_lora(base, photo: np.ndarray, cfg, dcfg, devices=None):
    """The one-shot DreamBooth LoRA of the paper on one photo (H, W, 3) in [0, 1]: the prompt
    "a photo of <rare token> <class>" of ``cfg`` (EnhanceConfig), the training of ``dcfg``, its
    micro-batches split across ``devices`` (``sculptjax.sharding.make_mesh``; default all local)."""
    import jax
    import jax.numpy as jnp

    from sculptjax.diffusion.dreambooth import train_dreambooth
    from sculptjax.diffusion.enhance import instance_prompt
    from sculptjax.pipeline.enhance_images import image_latent
    from sculptjax.diffusion.schedules import ScheduleConfig, alphas_cumprod_from_config
    from sculptjax.models.pipeline import encode_prompt_sdxl, sdxl_conditioning, sdxl_time_ids

    z = image_latent(base.vae, photo)
    emb = encode_prompt_sdxl(encoders_on_device(base), [instance_prompt(cfg.class_name, cfg.rare_token)],
                             do_classifier_free_guidance=False)
    cond, _ = sdxl_conditioning(emb, sdxl_time_ids(photo.shape[:2]))
    ac = jnp.asarray(alphas_cumprod_from_config(ScheduleConfig.from_dict(base.scheduler_config or {})))
    # the frozen UNet is on the device for the training only (the weights stay in host memory)
    return train_dreambooth(base.unet.module, jax.device_put(base.unet.params), z, cond, ac, dcfg,
                            jax.random.PRNGKey(dcfg.seed), devices=devices).lora
