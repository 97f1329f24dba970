"""sculptjax.pipeline: content-hashed stages, recentring, segmentation, the enhancement on images
(its models and compiled program), the composed ``sculpt``, traced-knob groups and the sweep run
function."""

from sculptjax.pipeline.config import PipelineConfig
from sculptjax.pipeline.config import resolve_stage_precisions, stage_precision, stage_precisions
from sculptjax.pipeline.enhance_fn import TRACED_KNOBS, EnhanceFn, make_enhance_fn, program_settings, run_enhance_fn
from sculptjax.pipeline.enhance_images import (EnhancedImage, enhance_photo, enhance_photo_grid, image_latent,
                                               prompt_conds)
from sculptjax.pipeline.enhance_models import (SDXL_FOLDERS, EnhanceCache, EnhanceWeights, find_enhance_weights,
                                               load_enhance_weights, train_photo_lora)
from sculptjax.pipeline.group import GROUPED_KEYS, sculpt_group, traced_group_key
from sculptjax.pipeline.recenter import Recenter, apply_recenter, photo_camera, recenter_params
from sculptjax.pipeline.sculpt import STAGES, SculptResult, check_sculpt_inputs, load_pipeline_config, sculpt
from sculptjax.pipeline.segment import find_sam, object_mask, segment, segment_clean_background
from sculptjax.pipeline.stages import StageResult, file_digest, read_stage_log, run_stage
from sculptjax.pipeline.sweep_run import sculpt_run
from sculptjax.pipeline.memory_plan import StagePlan, plan_table, plans_json
from sculptjax.pipeline.plan_stages import PLAN_GROUPS, Architectures, plan_flow

__all__ = [
    # the enhancement on images (paper sec. 3.3) and its compiled, sharded program
    "EnhancedImage", "enhance_photo", "enhance_photo_grid", "image_latent", "prompt_conds", "TRACED_KNOBS",
    "EnhanceFn", "make_enhance_fn", "run_enhance_fn", "program_settings",
    # the enhancement's model folders, loading, the photo's LoRA
    "SDXL_FOLDERS", "EnhanceWeights", "EnhanceCache", "find_enhance_weights", "load_enhance_weights", "train_photo_lora",
    # object masks and recentring
    "segment", "segment_clean_background", "find_sam", "object_mask",
    "Recenter", "apply_recenter", "photo_camera", "recenter_params",
    # the composed pipeline, its stages, sweep groups and the sweep run function
    "PipelineConfig", "STAGES", "SculptResult", "sculpt", "check_sculpt_inputs", "load_pipeline_config",
    "StageResult", "file_digest", "read_stage_log", "run_stage",
    "GROUPED_KEYS", "sculpt_group", "traced_group_key", "sculpt_run",
    # the memory plan of every stage (docs/precision.md)
    "StagePlan", "plan_flow", "plan_table", "plans_json", "PLAN_GROUPS", "Architectures",
    # the precision each network stage runs in (docs/precision.md)
    "resolve_stage_precisions", "stage_precision", "stage_precisions",
]
