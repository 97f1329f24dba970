"""Segment Anything (Kirillov et al. 2023) in Flax, with a strict loader of transformers folders."""

from sculptjax.models.sam.config import SamConfig, SamMaskDecoderConfig, SamPromptEncoderConfig, SamVisionConfig
from sculptjax.models.sam.load import SAM_REPO_IDS, Sam, load_sam
from sculptjax.models.sam.model import SamModel
from sculptjax.models.sam.predict import SamImageEmbedding, embed_image, predict_masks
from sculptjax.models.sam.processing import SamProcessorConfig, postprocess_masks, preprocess_image

__all__ = ["SamConfig", "SamVisionConfig", "SamPromptEncoderConfig", "SamMaskDecoderConfig", "SamModel",
           "Sam", "load_sam", "SAM_REPO_IDS", "SamProcessorConfig", "preprocess_image", "postprocess_masks",
           "SamImageEmbedding", "embed_image", "predict_masks"]
