# Single-view reconstruction with Zero-1-to-3 SDS: the official Image Sculpting run
# (configs/zero123.yaml of the official code / threestudio's zero123 system).
# Implicit volume of radius 2, hash grid 16 levels x 2 features, table 2^19, base 16, scale 1.447269,
# 64-wide MLP with 2 hidden layers, blob density (scale 10, std 0.5) with softplus, 512 samples per ray.
# Reference view: elevation 0, azimuth 0, distance 3.8, fovy 20, rendered at 128/256/512 (steps 400, 800).
# Random views: 64/128/256 with batch 4/2/1, elevation -10..80, azimuth -180..180.
# Zero-1-to-3 XL guidance scale 3; SDS t-range annealed [0.4, 0.85] -> [0.2, 0.5] over 200 steps;
# w(t) = 1 - abar_t, renders resized to 256 before VAE encoding. Adam lr 0.01, betas (0.9, 0.99).
# Usage: sculptjax reconstruct IMAGE.png --config configs/reconstruct/zero123.yaml --out DIR [key=value ...]
seed: 0
steps: 1000
num_samples: 512
num_importance: 0
background:
- 1.0
- 1.0
- 1.0
chunk: 2048
checkpoint_every: 100
field:
  radius: 2.0
  n_levels: 16
  n_features_per_level: 2
  log2_hashmap_size: 19
  base_resolution: 16
  per_level_scale: 1.447269
  mlp_width: 64
  mlp_hidden_layers: 2
  blob_scale: 10.0
  blob_std: 0.5
optim:
  lr: 0.01
  beta1: 0.9
  beta2: 0.99
  eps: 1.0e-15
reference:
  elevation: 0.0
  azimuth: 0.0
  distance: 3.8
  fovy: 20.0
  resolutions:
  - 128
  - 256
  - 512
  milestones:
  - 400
  - 800
random_views:
  resolutions:
  - 64
  - 128
  - 256
  batch_sizes:
  - 4
  - 2
  - 1
  milestones:
  - 400
  - 800
  elevation_range:
  - -10.0
  - 80.0
  azimuth_range:
  - -180.0
  - 180.0
  distance_range:
  - 3.8
  - 3.8
  fovy_range:
  - 20.0
  - 20.0
guidance:
  model: bennyguo/zero123-xl-diffusers
  guidance_scale: 3.0
  min_step_percent:
  - 0.4
  - 0.2
  max_step_percent:
  - 0.85
  - 0.5
  anneal_steps:
  - 0
  - 200
  resolution: 256
loss:
  sds: 0.1
  rgb: 500.0
  mask: 50.0
  normal_smooth: 8.0
  normal_smooth_3d: 8.0
  orientation: 1.0
  sparsity: 0.1
  opaque: 0.1
