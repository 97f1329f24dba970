"""The pipeline's inpaint stage: the background the blend-in pastes around the edited object.

A case's own background wins. Otherwise ``inpaint.method`` picks the fill: 'sdxl' (the SDXL
inpainting pipeline, ``diffusion.sdxl_inpaint``), a classical method ('biharmonic', 'telea'), or
'auto': SDXL when its folder is found, else ``inpaint.classical``. The folder is ``inpaint.weights``
(a path or repo id), else ``<enhance.weights>/stable-diffusion-xl-1.0-inpainting-0.1``, else the repo
``diffusers/stable-diffusion-xl-1.0-inpainting-0.1`` in the local Hugging Face cache (never the
network). The method that ran and its folder are in the stage's summary (``stage.json``, the
run's ``manifest.json``) and in its hash, so installing the weights later re-runs the stage.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Tuple

from sculptjax.diffusion.inpaint import CLASSICAL_INPAINT_METHODS
from sculptjax.diffusion.inpaint_sdxl import SDXL_INPAINT_REPO
from sculptjax.errors import ConfigError, MissingWeightsError
from sculptjax.io.images import load_image, load_mask, save_image
from sculptjax.pipeline.config import stage_precision

__all__ = ["SDXL_INPAINT_FOLDER", "INPAINT_STAGE_METHODS", "find_inpaint_weights", "inpaint_method", "stage_inpaint"]

SDXL_INPAINT_FOLDER = SDXL_INPAINT_REPO.split("/")[1]
"""The SDXL inpainting folder's name inside ``enhance.weights``."""

INPAINT_STAGE_METHODS = ("auto", "sdxl") + CLASSICAL_INPAINT_METHODS


def find_inpaint_weights(cfg) -> Optional[Path]:
    """The SDXL inpainting folder for pipeline config ``cfg``, or None when none is on this machine.

    An explicit ``inpaint.weights`` that does not resolve raises MissingWeightsError.
    """
    from sculptjax.io.weights import resolve_model_dir

    if cfg.inpaint.weights:
        return resolve_model_dir(cfg.inpaint.weights)
    if cfg.enhance.weights:
        d = Path(cfg.enhance.weights) / SDXL_INPAINT_FOLDER
        if d.is_dir():
            return d
    try:
        return resolve_model_dir(SDXL_INPAINT_REPO)
    except MissingWeightsError:
        return None


def inpaint_method(cfg) -> Tuple[str, Optional[Path]]:
    """(the fill method that will run, the SDXL folder or None); validates ``cfg.inpaint``.

    method 'sdxl' without a folder raises MissingWeightsError before the stage starts.
    """
    ic = cfg.inpaint
    if ic.method not in INPAINT_STAGE_METHODS:
        raise ConfigError(f"inpaint.method={ic.method!r} is not one of {list(INPAINT_STAGE_METHODS)}")
    if ic.classical not in CLASSICAL_INPAINT_METHODS:
        raise ConfigError(f"inpaint.classical={ic.classical!r} is not one of {list(CLASSICAL_INPAINT_METHODS)}")
    if ic.method in CLASSICAL_INPAINT_METHODS:
        return ic.method, None
    folder = find_inpaint_weights(cfg)
    if folder is not None:
        return "sdxl", folder
    if ic.method == "sdxl":
        raise MissingWeightsError(
            f"inpaint.method=sdxl needs the SDXL inpainting folder: set inpaint.weights, put {SDXL_INPAINT_FOLDER}/ "
            f"in enhance.weights, or {SDXL_INPAINT_REPO} in the local Hugging Face cache (`huggingface-cli download "
            f"{SDXL_INPAINT_REPO}`); or set inpaint.method=auto / {ic.classical}")
    return ic.classical, None


def stage_inpaint(cfg, background, mask_files, method: str, folder: Optional[Path]):
    """The stage function: writes ``background.png``; summary {'method', 'weights', 'source'}."""
    def fn(d: Path):
        if background is not None:
            bg, _ = load_image(background)
            return {"background": save_image(d / "background.png", bg)}, {"method": "given", "source": "given"}
        from sculptjax.diffusion.inpaint import inpaint_background

        rgb, _ = load_image(mask_files["image"])
        m = load_mask(mask_files["mask"])
        ic = cfg.inpaint
        weights = None if folder is None else str(folder)
        if weights is not None and method == "sdxl":
            from sculptjax.models.pipeline import load_pipeline

            weights = load_pipeline(weights, stage_precision(cfg, "inpaint"))
        bg = inpaint_background(rgb, m, method=method, dilation=ic.dilation, weights=weights, seed=cfg.seed,
                                sdxl=ic.sdxl)
        summary = {"method": method, "source": method}
        if folder is not None:
            summary["weights"] = str(folder)
        return {"background": save_image(d / "background.png", bg)}, summary
    return fn
