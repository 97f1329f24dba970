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
from sculptjax.diffusion.inpaint import INPAINT_METHODS, inpaint_background
from sculptjax.diffusion.pnp import (BlendIn, ControlFn, PnPResult, UNetFn, controlled_eps_fn, injection_gates,
                                     make_pnp_cond, pnp_sample)
from sculptjax.diffusion.inversion import invert_latent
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
    "inpaint_background", "INPAINT_METHODS",
    # Plug-and-Play injection sampling and latent inversion
    "BlendIn", "PnPResult", "pnp_sample", "make_pnp_cond", "injection_gates", "controlled_eps_fn", "UNetFn",
    "ControlFn", "invert_latent",
]
