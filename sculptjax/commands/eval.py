"""`sculptjax eval --manifest FILE --out DIR`: SculptingBench metrics and Table 1 for a set of edits."""

from __future__ import annotations

from sculptjax.cli_options import add_precision_option


def add_parser(sub) -> None:
    p = sub.add_parser(
        "eval", help="score edits with DINO, CLIP-I and D-RMSE and write Table 1",
        description="Read a manifest (.csv/.json/.yaml rows of input, coarse, enhanced, category, method), "
                    "compute DINO and CLIP-I (input vs enhanced) and D-RMSE (MiDaS depth of coarse vs "
                    "enhanced), and write results.csv, table1.md and table1.tex into --out (all or none). "
                    "Models are read from local folders or the local Hugging Face cache, never downloaded.")
    p.add_argument("--manifest", required=True, help="manifest file (.csv, .json or .yaml)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--dino", default=None, help="DINO ViT folder or repo id (default facebook/dino-vits16)")
    p.add_argument("--clip", default=None, help="CLIP folder or repo id (default openai/clip-vit-base-patch32)")
    p.add_argument("--midas", default=None, help="DPT folder or repo id (default Intel/dpt-hybrid-midas; "
                                                 "Intel/dpt-large also works)")
    p.add_argument("--depth-scaling", default="raw", choices=["raw", "normalized", "max255", "aligned"],
                   help="how MiDaS depths are scaled before the RMSE (default: raw output)")
    p.add_argument("--background", default="white", choices=["white", "black"],
                   help="what transparent pixels of RGBA images are composited onto")
    p.add_argument("--metrics", default="dino,clip_i,d_rmse", help="comma-separated subset to compute")
    p.add_argument("--batch-size", type=int, default=8, help="images per network call")
    add_precision_option(p, "fp32", "the metrics networks (fp32 keeps scores comparable)")
    p.add_argument("--allow-pickle", action="store_true",
                   help="also read pytorch_model.bin (torch weights_only) from folders without safetensors")
    p.set_defaults(func=run)


def run(args) -> int:
    from sculptjax.errors import InputError
    from sculptjax.io.atomic import check_output_dir
    from sculptjax.metrics import evaluate, load_manifest, summary_markdown, write_tables

    if args.batch_size < 1:
        raise InputError(f"--batch-size must be at least 1, got {args.batch_size}")
    metrics = tuple(m.strip() for m in args.metrics.split(",") if m.strip())
    examples = load_manifest(args.manifest)
    check_output_dir(args.out)
    rows = evaluate(examples, dino=args.dino, clip=args.clip, midas=args.midas, depth_scaling=args.depth_scaling,
                    background=args.background, metrics=metrics, batch_size=args.batch_size,
                    allow_pickle=args.allow_pickle, precision=args.precision)
    paths = write_tables(rows, args.out)
    print(summary_markdown(rows), end="")
    for name, path in paths.items():
        print(f"wrote {path}")
    return 0
