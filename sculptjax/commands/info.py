"""`sculptjax info`: versions, devices, and which model folders were found locally."""

from __future__ import annotations

import importlib.metadata as md

# Model folders the stages look for, by role: (repo id, what needs it).
KNOWN_MODELS = {
    "sdxl_base": ("stabilityai/stable-diffusion-xl-base-1.0", "enhance"),
    "sdxl_refiner": ("stabilityai/stable-diffusion-xl-refiner-1.0", "enhance (refiner)"),
    "controlnet_depth": ("diffusers/controlnet-depth-sdxl-1.0", "enhance (depth control)"),
    "sdxl_inpaint": ("diffusers/stable-diffusion-xl-1.0-inpainting-0.1", "inpaint (background fill)"),
    "zero123": ("bennyguo/zero123-xl-diffusers", "reconstruct (SDS guidance)"),
    "dino": ("facebook/dino-vits16", "eval (DINO)"),
    "clip": ("openai/clip-vit-base-patch32", "eval (CLIP-I)"),
    "midas": ("Intel/dpt-hybrid-midas", "eval (D-RMSE)"),
    "sam": ("facebook/sam-vit-base", "mask (SAM; -large and -huge are used too)"),
}

_PACKAGES = ["jax", "jaxlib", "flax", "optax", "optimistix", "trimesh", "xatlas", "manifold3d",
             "scikit-image", "OpenEXR", "safetensors", "torch", "diffusers", "transformers", "libigl",
             "embreex", "ray"]


def add_parser(sub) -> None:
    p = sub.add_parser("info", help="print versions, devices and the model folders found locally",
                       description="Print package versions, JAX devices, and for each model the "
                                   "stages need whether it is in the local Hugging Face cache.")
    p.set_defaults(func=run)


def run(args) -> int:
    import jax

    from sculptjax import __version__
    from sculptjax.errors import MissingWeightsError
    from sculptjax.io.weights import hf_cache_dir, resolve_model_dir

    print(f"sculptjax {__version__}")
    print("packages:")
    for name in _PACKAGES:
        try:
            print(f"  {name:14s} {md.version(name)}")
        except md.PackageNotFoundError:
            print(f"  {name:14s} (not installed)")
    print(f"devices: {', '.join(str(d) for d in jax.devices())} (backend {jax.default_backend()})")
    cache = hf_cache_dir()
    print(f"model folders (local Hugging Face cache {cache}; never downloaded):")
    for role, (repo, used_by) in KNOWN_MODELS.items():
        try:
            where = str(resolve_model_dir(repo))
        except MissingWeightsError:
            where = "missing"
        print(f"  {role:17s} {repo:45s} {used_by:28s} {where}")
    return 0
