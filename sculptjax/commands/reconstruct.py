"""`sculptjax reconstruct IMAGE --config ... --out DIR`: single-view NeRF with Zero-1-to-3 SDS."""

from __future__ import annotations

from pathlib import Path
from sculptjax.cli_options import add_precision_option, positive_int


def add_parser(sub) -> None:
    p = sub.add_parser(
        "reconstruct", help="lift the object in an RGBA image to a NeRF (Zero-1-to-3 SDS) and export a mesh",
        description="Train a hash-grid NeRF whose reference view matches IMAGE and whose other views "
                    "satisfy Zero-1-to-3 through score distillation (the official Image Sculpting run: "
                    "configs/reconstruct/zero123.yaml), then export a textured mesh with sculptjax.extract. "
                    "IMAGE must carry the object mask as its alpha channel, or pass --mask. Checkpoints "
                    "go to OUT/checkpoints; --resume continues bit-identically.")
    p.add_argument("image", help="RGBA image of the object (alpha = mask), square, object centred")
    p.add_argument("--mask", default=None, help="mask image (white = object) when IMAGE has no alpha")
    p.add_argument("--config", default=None, help="YAML config (default: the schema defaults = "
                                                  "configs/reconstruct/zero123.yaml)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in OUT")
    p.add_argument("--no-export", action="store_true", help="skip the mesh export")
    p.add_argument("--devices", type=positive_int(0), default=0, help="local devices to split the rays across (0: all)")
    add_precision_option(p, "auto", "the Zero-1-to-3 guidance networks (the field and its gradients stay fp32)")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE",
                   help="config overrides right after IMAGE, e.g. steps=500 guidance.guidance_scale=5")
    p.add_argument("--set", nargs="+", action="extend", default=[], metavar="KEY=VALUE", dest="set_overrides",
                   help="more config overrides (may follow other options)")
    p.set_defaults(func=run)


def run(args) -> int:
    import json

    import numpy as np
    from rich.console import Console

    from sculptjax.config import config_to_yaml, load_config
    from sculptjax.io.atomic import atomic_path, check_output_dir, ensure_writable_dir
    from sculptjax.io.images import load_masked_image
    from sculptjax.nerf.config import ReconstructConfig
    from sculptjax.nerf.train import train_guided
    from sculptjax.nerf.zero123 import load_zero123_guidance
    from sculptjax.precision import resolve_precision
    from sculptjax.sharding import make_mesh

    console = Console(stderr=True)
    cfg = load_config(ReconstructConfig, args.config, list(args.overrides) + list(args.set_overrides)).validate()
    mesh = make_mesh(args.devices)
    precision = resolve_precision(args.precision).name
    rgb, mask = load_masked_image(args.image, args.mask)
    check_output_dir(args.out)
    r = cfg.reference
    guidance = load_zero123_guidance(cfg.guidance.model, rgb, mask, elevation=r.elevation, azimuth=r.azimuth,
                                     distance=r.distance, guidance_scale=cfg.guidance.guidance_scale,
                                     sds=cfg.guidance.sds_config(), precision=precision)
    out = ensure_writable_dir(args.out)
    with atomic_path(out / "config.yaml") as tmp:
        tmp.write_text(config_to_yaml(cfg))
    with atomic_path(out / "run.json") as tmp:
        tmp.write_text(json.dumps({"precision": precision, "guidance": str(cfg.guidance.model)}))
    state, history = train_guided(cfg, rgb, mask, guidance, out_dir=out, resume=args.resume, devices=mesh)
    with atomic_path(out / "losses.json") as tmp:
        tmp.write_text(json.dumps(history))
    console.print(f"trained {int(state.step)} steps; checkpoints in {out / 'checkpoints'}")
    if not args.no_export:
        from sculptjax.extract import Field, export_mesh, extract_textured_mesh
        from sculptjax.nerf.field import make_field_fn

        fcfg = cfg.field.field_config()
        rad = fcfg.radius
        field = Field(make_field_fn(fcfg), state.params, np.array([[-rad] * 3, [rad] * 3], np.float32))
        files = export_mesh(extract_textured_mesh(field).mesh, Path(out) / "mesh", name="reconstruction")
        console.print("mesh: " + ", ".join(files.values()))
    return 0
