"""The end-to-end pipeline: content-hashed stages, recentring, segmentation, the enhance stage,
the composed ``sculpt``, traced-knob groups and the sweep run function."""

from sculptjax.pipeline.config import PipelineConfig
from sculptjax.pipeline.group import GROUPED_KEYS, sculpt_group, traced_group_key
from sculptjax.pipeline.recenter import Recenter, apply_recenter, photo_camera, recenter_params
from sculptjax.pipeline.sculpt import STAGES, SculptResult, load_pipeline_config, sculpt
from sculptjax.pipeline.segment import segment_clean_background
from sculptjax.pipeline.stages import StageResult, file_digest, read_stage_log, run_stage
from sculptjax.pipeline.sweep_run import sculpt_run

__all__ = ["PipelineConfig", "GROUPED_KEYS", "sculpt_group", "traced_group_key", "Recenter", "apply_recenter",
           "photo_camera", "recenter_params", "STAGES", "SculptResult", "load_pipeline_config", "sculpt",
           "segment_clean_background", "StageResult", "file_digest", "read_stage_log", "run_stage", "sculpt_run"]
