"""Flax networks with strict weight loaders: UNet, ControlNet, VAE, CLIP text/vision, ViT (DINO), DPT
(MiDaS), LoRA, PnP injection, and the torch -> flax key converter."""

# --- vision encoders and depth (metrics / Zero-1-to-3 conditioning) ---
from sculptjax.models.vit import ViTConfig, ViTModel, load_dino  # noqa: E402
from sculptjax.models.clip_vision import CLIPVisionConfig, CLIPVisionModelWithProjection, load_clip_vision  # noqa: E402
from sculptjax.models.dpt import DPTConfig, DPTForDepthEstimation, load_midas  # noqa: E402

# --- VAE, CLIP text encoders, tokenizer, whole pipelines and SDXL conditioning ---
from sculptjax.models.vae import (AutoencoderKL, DiagonalGaussian, VAEConfig, decode_diffusion_latent,  # noqa: E402
                                  encode_diffusion_latent, from_diffusion_latent, load_vae,
                                  to_diffusion_latent, vae_decode, vae_encode)
from sculptjax.models.vae_tiling import vae_tiled_decode  # noqa: E402
from sculptjax.models.clip_text import (CLIPTextConfig, CLIPTextEncoder, CLIPTextOutput,  # noqa: E402
                                        clip_text_forward, load_text_encoder)
from sculptjax.models.tokenizer import CLIPTokenizer, load_tokenizer  # noqa: E402
from sculptjax.models.pipeline import (Component, Pipeline, SDXLPromptEmbeds, encode_prompt,  # noqa: E402
                                       encode_prompt_sdxl, load_pipeline, sdxl_conditioning,
                                       sdxl_refiner_time_ids, sdxl_time_ids, unet_eps_fn)

# --- UNet, ControlNet, PnP injection, LoRA, and the shared torch->flax converter ---
from sculptjax.models.convert import flax_to_torch, torch_to_flax  # noqa: E402
from sculptjax.models.unet_config import UNetConfig  # noqa: E402
from sculptjax.models.unet import UNet2DCondition  # noqa: E402
from sculptjax.models.controlnet import ControlNet  # noqa: E402
from sculptjax.models.injection import Injection, InjectionPlan, inject_site, pnp_plan  # noqa: E402
from sculptjax.models.load_unet import load_controlnet, load_unet, unet_from_config  # noqa: E402
from sculptjax.models.lora import LoRA, init_lora, load_lora, lora_state_dict, merge_lora, save_lora  # noqa: E402

# --- Segment Anything (object masks for the pipeline's mask stage) ---
from sculptjax.models.sam import Sam, SamImageEmbedding, embed_image, load_sam, predict_masks  # noqa: E402

__all__ = ["ViTConfig", "ViTModel", "load_dino", "CLIPVisionConfig", "CLIPVisionModelWithProjection",
           "load_clip_vision", "DPTConfig", "DPTForDepthEstimation", "load_midas", "AutoencoderKL",
           "DiagonalGaussian", "VAEConfig", "from_diffusion_latent", "load_vae", "to_diffusion_latent",
           "encode_diffusion_latent", "decode_diffusion_latent", "vae_decode", "vae_encode", "vae_tiled_decode", "CLIPTextConfig", "CLIPTextEncoder",
           "CLIPTextOutput", "clip_text_forward", "load_text_encoder", "CLIPTokenizer", "load_tokenizer",
           "Component", "Pipeline", "SDXLPromptEmbeds", "encode_prompt", "encode_prompt_sdxl",
           "load_pipeline", "sdxl_conditioning", "sdxl_refiner_time_ids", "sdxl_time_ids", "unet_eps_fn",
           "flax_to_torch", "torch_to_flax", "UNetConfig", "UNet2DCondition", "ControlNet", "Injection",
           "InjectionPlan", "inject_site", "pnp_plan", "load_controlnet", "load_unet", "unet_from_config",
           "LoRA", "init_lora", "load_lora", "lora_state_dict", "merge_lora", "save_lora",
           "Sam", "SamImageEmbedding", "embed_image", "load_sam", "predict_masks"]
