"""`sculptjax sculpt`: the whole pipeline on one photo, stage by stage, resumable."""

from __future__ import annotations

from sculptjax.cli_options import add_precision_option, positive_int


def add_parser(sub) -> None:
    p = sub.add_parser(
        "sculpt", help="run the whole pipeline on a photo (mask, recentre, reconstruct, edit, render, enhance, eval)",
        description="Run every stage on one photo into the run folder --out. Each stage writes "
                    "OUT/<stage>/ and is skipped on a re-run when its inputs and config are unchanged "
                    "(changing only enhance.params.tau_f re-runs only the enhancement and the metrics). "
                    "OUT/sheet.png shows input | mask | coarse | depth | enhanced; OUT/manifest.json lists "
                    "every file. A stage whose model folders are missing stops the run with a message "
                    "naming them, keeping all that was computed. Config: configs/pipeline/default.yaml "
                    "keys, overridden by key=value arguments.")
    p.add_argument("--image", required=True, help="the photo (RGB, or RGBA whose alpha is the object mask)")
    p.add_argument("--mask", default=None, help="object mask (white = object); default: alpha, else SAM when a "
                   "SAM folder is found, else the classical segmentation (mask.method)")
    p.add_argument("--point", default=None, metavar="X,Y", help="SAM prompt: a point on the object (photo pixels)")
    p.add_argument("--box", default=None, metavar="X0,Y0,X1,Y1", help="SAM prompt: a box around the object")
    p.add_argument("--class", dest="class_name", required=True, help="object class noun, e.g. dog")
    p.add_argument("--edit", required=True, help="edit spec YAML (configs/edits/)")
    p.add_argument("--mesh", default=None, help="an existing reconstruction of the object (skips reconstruct)")
    p.add_argument("--skeleton", default=None, help="skeleton JSON of the mesh, for pose edits")
    p.add_argument("--background", default=None, help="a ready background (skips inpainting)")
    p.add_argument("--category", default="", help="SculptingBench category, for the metrics table")
    p.add_argument("--config", default=None, help="pipeline YAML (default: schema defaults)")
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--devices", type=positive_int(0), default=None, help="local devices one run uses (0: all; the same as "
                                                             "the override devices=N)")
    add_precision_option(p, None, "every stage's networks but the metrics' (the same as the override precision=P)")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides, e.g. enhance.params.tau_f=0.3")
    p.set_defaults(func=run)


def run(args) -> int:
    from rich.console import Console

    from sculptjax.commands.segment import parse_numbers
    from sculptjax.pipeline.sculpt import load_pipeline_config, sculpt

    extra = [] if args.devices is None else [f"devices={args.devices}"]
    extra += [] if args.precision is None else [f"precision={args.precision}"]
    cfg = load_pipeline_config(args.config, list(args.overrides) + extra)
    for key in ("point", "box"):
        v = parse_numbers(getattr(args, key), 2 if key == "point" else 4, f"--{key}")
        if v is not None:
            setattr(cfg.mask, key, v)
    console = Console(stderr=True)
    res = sculpt(args.image, class_name=args.class_name, edit=args.edit, cfg=cfg, run_dir=args.out,
                 mask=args.mask, mesh=args.mesh, skeleton=args.skeleton, background=args.background,
                 category=args.category, console=console)
    print(f"wrote {args.out}/sheet.png and {args.out}/manifest.json")
    for k, v in res.metrics.items():
        print(f"  {k}: {v:.4f}")
    return 0
