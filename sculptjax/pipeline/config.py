"""The pipeline's config schema (``configs/pipeline/default.yaml`` overrides it, then key=value).

Defaults follow the paper and the official code: reference view (elevation 0, azimuth 0,
distance 3.8, fovy 20), recentring to at least 20 % of the area, marching cubes at 128, the
enhancement of ``sculptjax.diffusion.enhance.EnhanceConfig`` (tau_f 0.2, tau_A 0.5, 100 DDIM
steps, guidance 5, ControlNet scale 0.5, refiner for the last 10 %).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Dict, List, Optional

from sculptjax.diffusion.enhance import EnhanceConfig
from sculptjax.diffusion.inpaint_sdxl import SDXLInpaintConfig

__all__ = ["PipelineConfig", "MaskConfig", "RecenterConfig", "ReconstructConfig", "ExtractStageConfig",
           "RenderConfig", "InpaintConfig", "EnhanceStageConfig", "EvaluateConfig", "METHODS",
           "NETWORK_STAGES", "resolve_stage_precisions", "stage_precisions", "stage_precision"]

# Table 1's rows: 'coarse' is the coarse rendering composited on the background (no diffusion);
# the others are sculptjax.diffusion.enhance.ABLATIONS names.
METHODS = ("coarse", "ours", "sdedit_0.4", "sdedit_0.6", "dreambooth", "no_feature_injection",
           "no_attention_injection", "no_depth_control", "no_blend", "no_refiner",
           "inject_up0_attention", "inject_up1_attention", "inject_up01_resnets")


@dataclass
class MaskConfig:
    """method: 'auto' (given mask, else the image's alpha, else SAM when a SAM folder is found,
    else the classical clean-background segmentation), 'given', 'alpha', 'sam' or 'classical'
    ('segment' is its former name); weights: a transformers SamModel folder or repo id (None: the
    first of facebook/sam-vit-huge, -large, -base in the local Hugging Face cache); point [x, y]
    and box [x0, y0, x1, y1]: SAM's prompt in pixels of the photo (x = column; none: the
    classical mask's box, else the centre); threshold binarises soft masks."""

    method: str = "auto"
    threshold: float = 0.5
    weights: Optional[str] = None
    point: Optional[List[float]] = None
    box: Optional[List[float]] = None
    precision: Optional[str] = None  # SAM's; None: the pipeline's


@dataclass
class RecenterConfig:
    """enabled, min_area: the official bbox crop-and-scale of the photo for reconstruction.
    method: how the render is placed in the photo: 'bbox' (the official: the reference camera
    mapped back through the crop) or 'fit' (that camera refined by ``raster.fit_camera`` to the
    photo's mask, the reconstructed mesh's silhouette; ``pipeline/recenter.py``); fit_fovy: fit
    the field of view too; fit_size, fit_steps: the fit's resolution and Adam steps per start;
    fit_starts: how many of ``raster.DEFAULT_OFFSETS``' starts to run, in its order (the camera
    itself, then +-20 degrees azimuth, +-10 degrees elevation; fewer is faster when the bbox camera
    is near the photo's)."""

    enabled: bool = True
    min_area: float = 0.2
    method: str = "bbox"
    fit_fovy: bool = False
    fit_size: int = 128
    fit_steps: int = 150
    fit_starts: int = 5


@dataclass
class ReconstructConfig:
    """config: a reconstruct YAML (configs/reconstruct/*.yaml), None for the schema defaults (the
    official zero123 run, which configs/reconstruct/zero123.yaml spells out); guidance: the
    Zero-1-to-3 folder or repo id; overrides: key=value for the reconstruct config; precision:
    the guidance networks' (None: the pipeline's; the field and its gradients stay float32)."""

    config: Optional[str] = None
    guidance: str = "bennyguo/zero123-xl-diffusers"
    overrides: List[str] = field(default_factory=list)
    precision: Optional[str] = None


@dataclass
class ExtractStageConfig:
    resolution: int = 128
    threshold: Optional[float] = 25.0
    texture_size: int = 1024


@dataclass
class RenderConfig:
    """The coarse render (at the photo's size): the reference view and the shading: 'official' (the
    official code's pyrender lighting, ambient 0.1 plus a point light at the camera; Table 1 is
    measured on it) or 'albedo' (the texture alone)."""

    shading: str = "official"
    elevation: float = 0.0
    azimuth: float = 0.0
    distance: float = 3.8
    fovy: float = 20.0


@dataclass
class InpaintConfig:
    """The background fill under the dilated mask (a case's own background wins). method: 'auto'
    (SDXL inpainting when its folder is found, else ``classical``), 'sdxl', 'biharmonic' or 'telea';
    weights: the SDXL inpainting folder or repo id (``pipeline/inpaint_stage.py`` says where it is
    looked for otherwise); sdxl: its prompts and knobs; precision: the SDXL inpainting networks'
    (None: the pipeline's)."""

    method: str = "auto"
    classical: str = "biharmonic"
    dilation: int = 15
    weights: Optional[str] = None
    sdxl: SDXLInpaintConfig = field(default_factory=SDXLInpaintConfig)
    precision: Optional[str] = None


@dataclass
class EnhanceStageConfig:
    """method: a row of Table 1 (``METHODS``); weights: a folder holding the diffusers folders
    stable-diffusion-xl-base-1.0/, controlnet-depth-sdxl-1.0/, stable-diffusion-xl-refiner-1.0/
    (as ``sculptjax enhance --weights``); lora: a DreamBooth LoRA file, or train_lora to fit one on
    the photo first (lora_steps); size: the square size the diffusion runs at (1024 for SDXL);
    params: the enhancement's own knobs (tau_f, tau_A, guidance_scale, ...); precision: the SDXL
    networks' and DreamBooth's (None: the pipeline's)."""

    method: str = "ours"
    weights: Optional[str] = None
    lora: Optional[str] = None
    train_lora: bool = False
    lora_steps: int = 500
    size: int = 1024
    params: EnhanceConfig = field(default_factory=EnhanceConfig)
    precision: Optional[str] = None


@dataclass
class EvaluateConfig:
    """precision: the metrics networks' ('fp32' whatever the pipeline's, so that scores stay
    comparable across runs and machines; set it to measure in reduced precision)."""

    enabled: bool = True
    dino: str = "facebook/dino-vits16"
    clip: str = "openai/clip-vit-base-patch32"
    midas: str = "Intel/dpt-hybrid-midas"
    depth_scaling: str = "raw"
    precision: str = "fp32"


@dataclass
class PipelineConfig:
    """devices: how many local devices of the default backend one run uses (0: all; see
    ``sculptjax.sharding``); it changes where the work runs, not its result, so no stage hashes it.
    precision: auto | fp32 | bf16 | fp16 (``sculptjax.precision``; auto: bf16 on a GPU or TPU,
    fp32 on the CPU), the networks' of every stage whose own ``precision`` is None;
    ``resolve_stage_precisions`` writes the resolved name into each stage's config, so it is part
    of the stage's hash."""

    seed: int = 0
    devices: int = 0
    precision: str = "auto"
    stop_after: Optional[str] = None
    mask: MaskConfig = field(default_factory=MaskConfig)
    recenter: RecenterConfig = field(default_factory=RecenterConfig)
    reconstruct: ReconstructConfig = field(default_factory=ReconstructConfig)
    extract: ExtractStageConfig = field(default_factory=ExtractStageConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    inpaint: InpaintConfig = field(default_factory=InpaintConfig)
    enhance: EnhanceStageConfig = field(default_factory=EnhanceStageConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)


NETWORK_STAGES = ("mask", "reconstruct", "inpaint", "enhance", "evaluate")
"""The stages that run networks: each config has a ``precision`` field."""


def resolve_stage_precisions(cfg: PipelineConfig, backend: Optional[str] = None) -> PipelineConfig:
    """A copy of ``cfg`` whose stages' ``precision`` fields hold resolved names ('fp32' | 'bf16' |
    'fp16'): a stage's own value, else the pipeline's, 'auto' resolved for ``backend`` (default
    the default backend). Raises ConfigError naming the field of an unknown precision."""
    from sculptjax.errors import ConfigError
    from sculptjax.precision import resolve_precision

    def resolved(value, where):
        try:
            return resolve_precision(value, backend).name
        except ConfigError as e:
            raise ConfigError(f"{where}: {e}") from None

    top = resolved(cfg.precision, "precision")
    stages = {name: dataclasses.replace(getattr(cfg, name), precision=resolved(
        getattr(cfg, name).precision or top, f"{name}.precision")) for name in NETWORK_STAGES}
    return dataclasses.replace(cfg, **stages)


def stage_precisions(cfg: PipelineConfig) -> Dict[str, str]:
    """{stage: precision} of a config from ``resolve_stage_precisions`` (the run manifest's record)."""
    return {name: getattr(cfg, name).precision for name in NETWORK_STAGES}


def stage_precision(cfg: PipelineConfig, stage: str) -> str:
    """The resolved precision stage ``stage`` of ``cfg`` runs in (``cfg`` resolved or not)."""
    return getattr(resolve_stage_precisions(cfg), stage).precision
