"""`sculptjax enhance`: coarse render + photo -> photo-real edited image (Image Sculpting, Algorithm 1)."""

from __future__ import annotations

from pathlib import Path

from sculptjax.cli_options import add_precision_option, finite_float, positive_int
from sculptjax.pipeline.enhance_models import SDXL_FOLDERS, find_enhance_weights


def add_parser(sub) -> None:
    p = sub.add_parser(
        "enhance", help="turn a coarse render of the edited mesh into a photo-real image (SDXL + PnP)",
        description="The generative enhancement stage: DreamBooth LoRA (given with --lora, or trained with "
                    "--train-lora), depth-ControlNet DDIM inversion of the coarse render, Plug-and-Play "
                    "sampling with feature (tau_f) and self-attention (tau_A) injection, background blend-in "
                    "and the SDXL refiner. All images must have one size (H, W multiples of 8; 1024 for "
                    "SDXL). --weights DIR must hold the diffusers folders " +
                    ", ".join(f"DIR/{v[0]} ({v[2]})" for v in SDXL_FOLDERS.values()) + ". Settings: EnhanceConfig "
                    "keys, e.g. tau_f=0.3 tau_A=0.5 guidance_scale=5 use_refiner=false; --ablation NAME "
                    "picks a row of the paper's Table 1 (ours, sdedit_0.4, dreambooth, no_blend, ...). "
                    "Writes OUT/enhanced.png, OUT/background.png and OUT/enhance.json.")
    p.add_argument("--input", required=True, help="the original photo (PNG/JPEG)")
    p.add_argument("--coarse", required=True, help="coarse render of the edited mesh")
    p.add_argument("--depth", required=True, help="control depth rendered from the edited mesh (ControlNet input)")
    p.add_argument("--mask", required=True, help="object mask of the edited render (white = object)")
    p.add_argument("--photo-mask", default=None, help="object mask in the photo (area to inpaint; default --mask)")
    p.add_argument("--background", default=None, help="a ready background image (skips inpainting)")
    p.add_argument("--class", dest="class_name", required=True, help="object class, e.g. dog")
    p.add_argument("--weights", default=None, help="folder holding the model folders named above")
    p.add_argument("--lora", default=None, help="DreamBooth LoRA safetensors (diffusers format)")
    p.add_argument("--train-lora", action="store_true", help="train the DreamBooth LoRA on --input first")
    p.add_argument("--azimuth", type=finite_float(), default=None, help="mesh azimuth of the edit (view suffix rule)")
    p.add_argument("--ablation", default="ours", help="baseline / ablation name (default: ours)")
    p.add_argument("--config", default=None, help="YAML file of EnhanceConfig")
    p.add_argument("--devices", type=positive_int(0), default=0, help="local devices to split the work across (0: all)")
    add_precision_option(p, "auto", "the SDXL networks and the LoRA training (the VAE in fp32 under fp16)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="EnhanceConfig overrides")
    p.set_defaults(func=run)


def _load(path, what):
    from sculptjax.errors import InputError
    from sculptjax.io.images import load_image

    try:
        rgb, alpha = load_image(path)
    except FileNotFoundError:
        raise InputError(f"{what} {path} does not exist") from None
    return rgb, alpha


def run(args) -> int:
    import dataclasses
    import json
    import time

    import numpy as np

    from sculptjax.config import config_to_dict, load_config
    from sculptjax.diffusion.enhance import ABLATIONS, EnhanceConfig
    from sculptjax.errors import ConfigError
    from sculptjax.io.atomic import atomic_output_set, atomic_path, check_output_dir
    from sculptjax.precision import resolve_precision
    from sculptjax.sharding import make_mesh

    if args.ablation not in ABLATIONS:
        raise ConfigError(f"--ablation {args.ablation!r} is not one of {sorted(ABLATIONS)}")
    extra = dict(ABLATIONS[args.ablation], class_name=args.class_name)
    if args.azimuth is not None:
        extra["azimuth"] = args.azimuth
    extra = {k: list(v) if isinstance(v, tuple) else v for k, v in extra.items()}
    cfg = load_config(EnhanceConfig, args.config, args.overrides, extra=extra)
    if cfg.mode == "dreambooth" and not (args.lora or args.train_lora):
        raise ConfigError("--ablation dreambooth needs a LoRA: pass --lora FILE or --train-lora")
    photo, _ = _load(args.input, "--input")
    coarse, _ = _load(args.coarse, "--coarse")
    depth, _ = _load(args.depth, "--depth")
    mrgb, malpha = _load(args.mask, "--mask")
    mask = (malpha if malpha is not None else mrgb[..., 0]).astype(np.float32)
    pmask = None
    if args.photo_mask:
        prgb, palpha = _load(args.photo_mask, "--photo-mask")
        pmask = (palpha if palpha is not None else prgb[..., 0]).astype(np.float32)
    background = _load(args.background, "--background")[0] if args.background else None
    mesh = make_mesh(args.devices)
    precision = resolve_precision(args.precision).name
    found = find_enhance_weights(args.weights, cfg)
    out = check_output_dir(args.out)

    from sculptjax.diffusion.dreambooth import DreamBoothConfig, load_dreambooth_lora, save_dreambooth_lora
    from sculptjax.pipeline.enhance_models import load_enhance_weights, train_photo_lora
    from sculptjax.pipeline.enhance_images import enhance_photo
    from sculptjax.io.images import save_image

    t0 = time.perf_counter()
    base, controlnet, refiner = load_enhance_weights(found, precision)
    with atomic_output_set(out) as stage:
        lora = None
        if args.lora:
            lora = load_dreambooth_lora(args.lora, base.unet.params)
        elif args.train_lora:
            lora = train_photo_lora(base, photo, cfg, DreamBoothConfig(seed=cfg.seed, remat=True,
                                                                       precision=precision), devices=mesh)
            save_dreambooth_lora(stage / "lora" / "pytorch_lora_weights.safetensors", lora)
        if cfg.mode == "dreambooth" and lora is None:
            raise ConfigError("--ablation dreambooth needs a LoRA: pass --lora FILE or --train-lora")
        res = enhance_photo(base, photo=photo, coarse=coarse, control_depth=depth, mask=mask, cfg=cfg,
                            controlnet=controlnet, refiner=refiner, lora=lora, photo_mask=pmask,
                            background=background, devices=mesh)
        save_image(stage / "enhanced.png", res.image)
        save_image(stage / "background.png", res.background)
        report = {"prompt": res.prompt, "negative_prompt": res.negative_prompt, "ablation": args.ablation,
                  "seconds": round(time.perf_counter() - t0, 2), "config": config_to_dict(cfg), "precision": precision,
                  "weights": {k: str(v) for k, v in found.items()}, "lora": args.lora or bool(args.train_lora)}
        with atomic_path(stage / "enhance.json") as tmp:
            tmp.write_text(json.dumps(report, indent=1))
    print(f"enhance: wrote {Path(out) / 'enhanced.png'} ({res.prompt!r})")
    return 0

