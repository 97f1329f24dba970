"""The official ``config.json`` of every network the flow uses, shipped as package data.

``official_config(name)`` returns one of them as a dict: a memory plan builds the architectures
from these when the model folders are not on the machine (no weights are read). Each file holds
the values of the model's published config (its Hugging Face repository, ``OFFICIAL_CONFIGS``);
a folder's own ``config.json`` always wins where the folder is present.
"""

from __future__ import annotations

import json
from importlib import resources
from typing import Dict, Tuple

from sculptjax.errors import ConfigError

__all__ = ["OFFICIAL_CONFIGS", "official_config"]

OFFICIAL_CONFIGS: Dict[str, Tuple[str, str]] = {
    "sdxl-base/unet": ("stable-diffusion-xl-base-1.0.unet.json", "stabilityai/stable-diffusion-xl-base-1.0"),
    "sdxl-base/vae": ("stable-diffusion-xl-base-1.0.vae.json", "stabilityai/stable-diffusion-xl-base-1.0"),
    "sdxl-base/text_encoder": ("stable-diffusion-xl-base-1.0.text_encoder.json",
                               "stabilityai/stable-diffusion-xl-base-1.0"),
    "sdxl-base/text_encoder_2": ("stable-diffusion-xl-base-1.0.text_encoder_2.json",
                                 "stabilityai/stable-diffusion-xl-base-1.0"),
    "sdxl-base/scheduler": ("stable-diffusion-xl-base-1.0.scheduler.json", "stabilityai/stable-diffusion-xl-base-1.0"),
    "sdxl-refiner/unet": ("stable-diffusion-xl-refiner-1.0.unet.json", "stabilityai/stable-diffusion-xl-refiner-1.0"),
    "controlnet-depth": ("controlnet-depth-sdxl-1.0.json", "diffusers/controlnet-depth-sdxl-1.0"),
    "zero123/unet": ("zero123-xl-diffusers.unet.json", "bennyguo/zero123-xl-diffusers"),
    "zero123/vae": ("zero123-xl-diffusers.vae.json", "bennyguo/zero123-xl-diffusers"),
    "zero123/image_encoder": ("zero123-xl-diffusers.image_encoder.json", "bennyguo/zero123-xl-diffusers"),
    "sam-vit-base": ("sam-vit-base.json", "facebook/sam-vit-base"),
    "sam-vit-huge": ("sam-vit-huge.json", "facebook/sam-vit-huge"),
    "dino": ("dino-vits16.json", "facebook/dino-vits16"),
    "clip": ("clip-vit-base-patch32.json", "openai/clip-vit-base-patch32"),
    "midas": ("dpt-hybrid-midas.json", "Intel/dpt-hybrid-midas"),
}
"""name -> (file in this package, the Hugging Face repository whose config it is)."""


def official_config(name: str) -> dict:
    """The official config dict of network ``name`` (a key of ``OFFICIAL_CONFIGS``)."""
    if name not in OFFICIAL_CONFIGS:
        raise ConfigError(f"no official model config named {name!r}; known: {', '.join(OFFICIAL_CONFIGS)}")
    text = resources.files(__name__).joinpath(OFFICIAL_CONFIGS[name][0]).read_text(encoding="utf-8")
    return json.loads(text)
