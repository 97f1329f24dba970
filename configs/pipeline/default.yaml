# The pipeline's defaults (sculptjax/pipeline/config.py holds the schema; every key is optional).
seed: 0
devices: 0              # local devices one run uses (0: all of the default backend); not part of any stage hash
precision: auto         # auto | fp32 | bf16 | fp16 for every stage's networks (auto: bf16 on a GPU/TPU, fp32 on the CPU); docs/precision.md
mask:
  method: auto          # given mask, else the image's alpha, else SAM (a SAM folder found), else classical
recenter:
  enabled: true
  min_area: 0.2         # the official move_to_center.py
reconstruct:
  config: configs/reconstruct/zero123.yaml
  guidance: bennyguo/zero123-xl-diffusers
render:                 # the reference view of the official code
  elevation: 0.0
  azimuth: 0.0
  distance: 3.8
  fovy: 20.0
  shading: official      # pyrender-style lighting of the official code (ambient 0.1 + point light at the camera)
inpaint:
  method: auto          # SDXL inpainting when diffusers/stable-diffusion-xl-1.0-inpainting-0.1 is found, else classical
  classical: biharmonic
  sdxl:
    prompt: "empty background, nothing in the foreground, high quality photo, detailed"
    num_inference_steps: 20
    guidance_scale: 8.0
    strength: 0.99
enhance:
  method: ours          # a row of Table 1: coarse, ours, sdedit_0.4, sdedit_0.6, dreambooth, no_feature_injection, ...
  weights: null         # folder with stable-diffusion-xl-base-1.0/, controlnet-depth-sdxl-1.0/, stable-diffusion-xl-refiner-1.0/
  size: 1024
  params:
    tau_f: 0.2
    tau_A: 0.5
    num_inference_steps: 100
    guidance_scale: 5.0
    controlnet_scale: 0.5
evaluate:
  enabled: true
  dino: facebook/dino-vits16
  clip: openai/clip-vit-base-patch32
  midas: Intel/dpt-hybrid-midas
  depth_scaling: raw
