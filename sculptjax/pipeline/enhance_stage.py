"""The pipeline's enhance stage: the run's EnhanceConfig, its models and images, the stage itself.

The stage runs Algorithm 1 (``pipeline.enhance_photo``) at ``cfg.enhance.size`` on the photo, the
coarse render, its control depth and masks, and resizes the result back to the photo's size; the
'coarse' method writes the coarse render (Table 1's first row); a sweep group passes the image it
computed in one vmapped call (``pipeline.group``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict

import numpy as np

from sculptjax.io.images import load_image, load_mask, save_image
from sculptjax.pipeline.config import PipelineConfig, stage_precision

__all__ = ["stage_enhance", "enhance_weights", "enhance_params", "enhance_inputs", "resize_image"]


def stage_enhance(cfg, case, files, enhanced=None, cache=None):
    """The stage function; ``cache`` (an ``EnhanceCache``, or None) keeps the models and program."""
    def fn(d: Path):
        if enhanced is not None:  # computed by a grouped (vmapped) call of the sweep runner
            return {"enhanced": save_image(d / "enhanced.png", enhanced)}, {"method": cfg.enhance.method,
                                                                           "grouped": True}
        if cfg.enhance.method == "coarse":
            coarse, _ = load_image(files["coarse"])
            return {"enhanced": save_image(d / "enhanced.png", coarse)}, {"method": "coarse"}
        kwargs, params, size = enhance_inputs(cfg, case, files, d, cache)
        from sculptjax.pipeline.enhance_images import enhance_photo

        res = enhance_photo(cfg=params, **kwargs)
        img = res.image if res.image.shape[:2] == size else resize_image(res.image, size[::-1])
        return {"enhanced": save_image(d / "enhanced.png", img)}, {"method": cfg.enhance.method, "prompt": res.prompt}
    return fn


def enhance_weights(cfg, params):
    """The model folders the enhancement needs; MissingWeightsError (before the stage) if absent."""
    from sculptjax.pipeline.enhance_models import find_enhance_weights

    return find_enhance_weights(cfg.enhance.weights, params)


def enhance_params(cfg: PipelineConfig, case: dict):
    """The EnhanceConfig of a run: ``cfg.enhance.params`` with its method's ablation, class and azimuth."""
    import dataclasses

    from sculptjax.diffusion.enhance import ABLATIONS

    p = cfg.enhance.params
    over = dict(ABLATIONS[cfg.enhance.method], class_name=case["class"], azimuth=cfg.render.azimuth)
    return dataclasses.replace(p, **over)


def enhance_inputs(cfg: PipelineConfig, case: dict, files: Dict[str, str], d: Path, cache=None):
    """Load the models (or take them and the compiled program from ``cache``, an ``EnhanceCache``)
    and the stage's images at ``cfg.enhance.size``: (keyword arguments of ``enhance_photo`` but
    ``cfg``, the run's EnhanceConfig, the photo's (H, W))."""
    from PIL import Image

    from sculptjax.diffusion.dreambooth import DreamBoothConfig, load_dreambooth_lora, save_dreambooth_lora
    from sculptjax.pipeline.enhance_models import load_enhance_weights, train_photo_lora

    params = enhance_params(cfg, case)
    found = enhance_weights(cfg, params)
    precision = stage_precision(cfg, "enhance")
    models = load_enhance_weights(found, precision) if cache is None else cache.weights(found, precision)
    photo, _ = load_image(files["image"])
    S = cfg.enhance.size

    def rs(a, resample=Image.BILINEAR):
        return resize_image(a, (S, S), resample)

    lora = None
    if cfg.enhance.lora:
        lora = load_dreambooth_lora(cfg.enhance.lora, models.base.unet.params)
    elif cfg.enhance.train_lora:
        lora = train_photo_lora(models.base, rs(photo), params,
                                DreamBoothConfig(seed=params.seed, steps=cfg.enhance.lora_steps, remat=True,
                                                 precision=precision), devices=cfg.devices)
        save_dreambooth_lora(d / "lora" / "pytorch_lora_weights.safetensors", lora)
    kwargs = dict(base=models.base, controlnet=models.controlnet, refiner=models.refiner, lora=lora,
                  photo=rs(photo), coarse=rs(load_image(files["coarse"])[0]),
                  control_depth=rs(load_mask(files["control_depth"])),
                  mask=(rs(load_mask(files["render_mask"]), Image.NEAREST) > 0.5).astype(np.float32),
                  photo_mask=(rs(load_mask(files["mask"]), Image.NEAREST) > 0.5).astype(np.float32),
                  background=rs(load_image(files["background"])[0]), devices=cfg.devices,
                  enhance_fn=None if cache is None else cache.enhance_fn(found, params, cfg.devices, precision))
    return kwargs, params, photo.shape[:2]


def resize_image(a, size, resample=None):
    """(H, W[, C]) float image resized to ``size`` = (width, height), per channel in float (PIL 'F')."""
    from PIL import Image

    resample = Image.BILINEAR if resample is None else resample
    a = np.asarray(a, np.float32)
    chans = a[..., None] if a.ndim == 2 else a
    out = np.stack([np.asarray(Image.fromarray(chans[..., k], "F").resize(size, resample))
                    for k in range(chans.shape[-1])], -1)
    return out[..., 0] if a.ndim == 2 else out
