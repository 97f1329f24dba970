"""sculptjax.pipeline: the enhancement on images, its models and compiled program, stage caching,
the composed ``sculpt`` and traced-knob groups."""

from sculptjax.pipeline.config import PipelineConfig
from sculptjax.pipeline.enhance_fn import TRACED_KNOBS, EnhanceFn, make_enhance_fn, program_settings, run_enhance_fn
from sculptjax.pipeline.enhance_images import (EnhancedImage, enhance_photo, enhance_photo_grid, image_latent,
                                               prompt_conds)
from sculptjax.pipeline.enhance_models import (SDXL_FOLDERS, EnhanceWeights, find_enhance_weights,
                                               load_enhance_weights, train_photo_lora)
from sculptjax.pipeline.group import GROUPED_KEYS, sculpt_group, traced_group_key
from sculptjax.pipeline.sculpt import STAGES, SculptResult, load_pipeline_config, sculpt, sculpt_run

__all__ = [
    # the enhancement on images (paper sec. 3.3) and its compiled, sharded program
    "EnhancedImage", "enhance_photo", "enhance_photo_grid", "image_latent", "prompt_conds", "TRACED_KNOBS",
    "EnhanceFn", "make_enhance_fn", "run_enhance_fn", "program_settings",
    # the enhancement's model folders, loading, the photo's LoRA
    "SDXL_FOLDERS", "EnhanceWeights", "find_enhance_weights", "load_enhance_weights", "train_photo_lora",
    # the composed pipeline and sweep groups
    "PipelineConfig", "STAGES", "SculptResult", "sculpt", "sculpt_run", "load_pipeline_config",
    "GROUPED_KEYS", "sculpt_group", "traced_group_key",
]
