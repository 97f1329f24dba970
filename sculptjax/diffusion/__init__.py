"""sculptjax.diffusion: schedules, scheduler steps and sampling loops over model functions."""

from sculptjax.diffusion.ddim import (DDIMInverseSchedule, DDIMSchedule, StepOutput, add_noise,
                                      ddim_inverse_schedule, ddim_inverse_step, ddim_schedule, ddim_step,
                                      predict_x0_eps)
from sculptjax.diffusion.euler import (EulerSchedule, euler_add_noise, euler_scale_model_input, euler_schedule,
                                       euler_step)
from sculptjax.diffusion.sampling import (SampleResult, ddim_invert, ddim_sample, euler_sample, guided_eps,
                                          rescale_noise_cfg)
from sculptjax.diffusion.blend import (OFFICIAL_DILATION, blend_in, dilate_mask, latent_mask, noise_to_level,
                                       resize_mask_nearest)
from sculptjax.diffusion.inpaint import CLASSICAL_INPAINT_METHODS, INPAINT_METHODS, inpaint_background
from sculptjax.diffusion.inpaint_sdxl import (SDXL_INPAINT_REPO, InpaintLatents, InpaintResult, SDXLInpaintConfig,
                                              check_inpainting_pipeline, inpaint_mask_latent, inpaint_sample,
                                              inpaint_schedule, inpaint_start, sdxl_inpaint)
from sculptjax.diffusion.pnp import (BlendIn, ControlFn, PnPResult, UNetFn, controlled_eps_fn, injection_gates,
                                     make_pnp_cond, pnp_sample)
from sculptjax.diffusion.inversion import invert_latent
from sculptjax.diffusion.refiner import base_steps, handoff_cutoff, refine, refiner_start_index
from sculptjax.diffusion.sdedit import sdedit_sample, sdedit_start_index
from sculptjax.diffusion.dreambooth import (DreamBoothConfig, DreamBoothResult, denoising_loss, load_dreambooth_lora,
                                            save_dreambooth_lora, train_dreambooth)
from sculptjax.diffusion.enhance import (ABLATIONS, OFFICIAL_NEGATIVE_PROMPT, EnhanceConds, EnhanceConfig,
                                         EnhanceModels, EnhanceResult, ablation_config, enhance_latents,
                                         inversion_prompt, instance_prompt, sdxl_control_fn, sdxl_unet_fn,
                                         select_injection_plan, view_of_azimuth, view_prompts)
from sculptjax.diffusion.schedules import (ScheduleConfig, alphas_cumprod_from_config, betas_from_config,
                                           discrete_timesteps, load_schedule_config)

__all__ = [
    # schedules
    "ScheduleConfig", "load_schedule_config", "betas_from_config", "alphas_cumprod_from_config",
    "discrete_timesteps",
    # DDIM
    "DDIMSchedule", "DDIMInverseSchedule", "StepOutput", "ddim_schedule", "ddim_inverse_schedule", "ddim_step",
    "ddim_inverse_step", "add_noise", "predict_x0_eps",
    # Euler
    "EulerSchedule", "euler_schedule", "euler_step", "euler_scale_model_input", "euler_add_noise",
    # sampling loops
    "SampleResult", "guided_eps", "rescale_noise_cfg", "ddim_sample", "ddim_invert", "euler_sample",
    # background blend-in and inpainting
    "dilate_mask", "resize_mask_nearest", "latent_mask", "noise_to_level", "blend_in", "OFFICIAL_DILATION",
    "inpaint_background", "INPAINT_METHODS", "CLASSICAL_INPAINT_METHODS",
    # SDXL inpainting (9-channel UNet)
    "SDXL_INPAINT_REPO", "SDXLInpaintConfig", "InpaintLatents", "InpaintResult", "inpaint_start",
    "inpaint_mask_latent", "inpaint_schedule", "inpaint_sample", "check_inpainting_pipeline", "sdxl_inpaint",
    # Plug-and-Play injection sampling and latent inversion
    "BlendIn", "PnPResult", "pnp_sample", "make_pnp_cond", "injection_gates", "controlled_eps_fn", "UNetFn",
    "ControlFn", "invert_latent",
    # SDXL refiner hand-off and SDEdit
    "handoff_cutoff", "base_steps", "refiner_start_index", "refine", "sdedit_start_index", "sdedit_sample",
    # one-shot DreamBooth LoRA
    "DreamBoothConfig", "DreamBoothResult", "denoising_loss", "train_dreambooth", "save_dreambooth_lora",
    "load_dreambooth_lora",
    # the enhancement stage (paper sec. 3.3)
    "EnhanceConfig", "ABLATIONS", "ablation_config", "OFFICIAL_NEGATIVE_PROMPT", "view_of_azimuth", "view_prompts",
    "instance_prompt", "inversion_prompt", "sdxl_unet_fn", "sdxl_control_fn", "select_injection_plan",
    "EnhanceModels", "EnhanceConds", "EnhanceResult", "enhance_latents",
]
