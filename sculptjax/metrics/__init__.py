"""SculptingBench metrics: DINO, CLIP-I and D-RMSE on any image pairs, and Table-1 style tables."""

from sculptjax.metrics.clip_i import clip_i_score
from sculptjax.metrics.d_rmse import SCALINGS, d_rmse, depth_rmse
from sculptjax.metrics.dino import dino_score
from sculptjax.metrics.evaluate import METRICS, Example, evaluate
from sculptjax.metrics.handles import MetricModel, resolve
from sculptjax.metrics.manifest import load_manifest
from sculptjax.metrics.preprocess import (CLIP_SPEC, DINO_SPEC, VIT_PROCESSOR_SPEC, PreprocessSpec, dpt_spec,
                                          preprocess, preprocess_batch, resize_crop, to_rgb)
from sculptjax.metrics.tables import CATEGORIES, rows_csv, summarize, summary_latex, summary_markdown, write_tables

__all__ = [
    "dino_score", "clip_i_score", "d_rmse", "depth_rmse", "SCALINGS", "evaluate", "Example", "METRICS",
    "MetricModel", "resolve", "load_manifest",
    "PreprocessSpec", "DINO_SPEC", "CLIP_SPEC", "VIT_PROCESSOR_SPEC", "dpt_spec", "preprocess",
    "preprocess_batch", "resize_crop", "to_rgb",
    "CATEGORIES", "rows_csv", "summarize", "summary_markdown", "summary_latex", "write_tables",
]
