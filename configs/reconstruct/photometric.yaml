# Multi-view photometric reconstruction (no guidance) of posed RGBA views: validates the field and
# the volume renderer on known scenes (the demo asset rendered from 32-64 views, see
# sculptjax/demo/stage_reconstruct.py). A smaller hash grid than the zero123 run: 64-96 px views
# need no 4096^3 finest level. Random rays from all views per step, occupancy-grid sampling,
# importance resampling, Adam with exponential lr decay to lr_end_factor.
seed: 0
steps: 700
rays_per_step: 2048
num_samples: 40
num_importance: 0
scan_chunk: 50
occupancy_resolution: 64
occupancy_every: 50
occupancy_threshold: 0.01
background:
- 1.0
- 1.0
- 1.0
mask_weight: 1.0
lr_end_factor: 0.1
field:
  radius: 1.0
  n_levels: 8
  n_features_per_level: 2
  log2_hashmap_size: 16
  base_resolution: 16
  per_level_scale: 1.5
  mlp_width: 64
  mlp_hidden_layers: 2
  blob_scale: 5.0
  blob_std: 0.5
optim:
  lr: 0.01
  beta1: 0.9
  beta2: 0.99
  eps: 1.0e-15
