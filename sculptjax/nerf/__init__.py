"""sculptjax.nerf: hash-grid NeRF, volume rendering, SDS with Zero-1-to-3 guidance, training.

Single-view reconstruction of the paper (threestudio's zero123 system, the official run's
defaults) and a photometric multi-view mode used to validate the field and renderer.
"""

from sculptjax.nerf.config import PhotometricConfig, ReconstructConfig
from sculptjax.nerf.field import FieldConfig, field_apply, field_with_normals, init_field, make_field_fn
from sculptjax.nerf.field_loader import FIELD_LOADER, is_nerf_run, load_nerf_field
from sculptjax.nerf.hash_encoding import HashEncodingConfig, hash_encode, hash_encoding_layout, init_hash_encoding
from sculptjax.nerf.losses import (LossWeights, mask_loss, normal_smooth_2d_loss, normal_smooth_3d_loss,
                                   opaque_loss, orientation_loss, rgb_loss, sparsity_loss)
from sculptjax.nerf.photometric import check_views, psnr, render_eval, train_photometric
from sculptjax.nerf.sampling import (OccupancyGrid, importance_edges, occupancy_grid_init, occupancy_grid_update,
                                     ray_aabb, stratified_edges)
from sculptjax.nerf.sds import (SDSConfig, ViewBatch, ddpm_alphas_cumprod, make_sds_guidance, sample_timesteps,
                                sds_loss, sds_weight, timestep_range)
from sculptjax.nerf.train import (GuidedStepCache, TrainState, check_finite, make_guided_step, phases,
                                  restore_checkpoint, save_checkpoint, train_guided)
from sculptjax.nerf.volume_render import (RenderConfig, camera_rays, composite, render_image, render_ray_sets,
                                          render_rays, render_rays_chunked)
from sculptjax.nerf.zero123 import Zero123Guidance, check_zero123_folder, load_zero123_guidance, relative_pose

__all__ = [
    "PhotometricConfig", "ReconstructConfig",
    "FieldConfig", "field_apply", "field_with_normals", "init_field", "make_field_fn",
    "FIELD_LOADER", "is_nerf_run", "load_nerf_field",
    "HashEncodingConfig", "hash_encode", "hash_encoding_layout", "init_hash_encoding",
    "LossWeights", "mask_loss", "normal_smooth_2d_loss", "normal_smooth_3d_loss", "opaque_loss",
    "orientation_loss", "rgb_loss", "sparsity_loss",
    "check_views", "psnr", "render_eval", "train_photometric",
    "OccupancyGrid", "importance_edges", "occupancy_grid_init", "occupancy_grid_update", "ray_aabb",
    "stratified_edges",
    "SDSConfig", "ViewBatch", "ddpm_alphas_cumprod", "make_sds_guidance", "sample_timesteps", "sds_loss",
    "sds_weight", "timestep_range",
    "GuidedStepCache", "TrainState", "check_finite", "make_guided_step", "phases", "restore_checkpoint",
    "save_checkpoint", "train_guided",
    "RenderConfig", "camera_rays", "composite", "render_image", "render_ray_sets", "render_rays", "render_rays_chunked",
    "Zero123Guidance", "check_zero123_folder", "load_zero123_guidance", "relative_pose",
]
