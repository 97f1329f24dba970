"""`sculptjax demo`: run every stage on the built-in demo scene (no downloads)."""

from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser(
        "demo", help="run the pipeline on the built-in demo creature",
        description="Build the demo creature (a rigged, textured, watertight mesh made of fused "
                    "primitives, with a procedural background), write it, and run each stage "
                    "that is available on it: coarse render, edits, extraction, reconstruction, "
                    "automatic rigging of the reconstruction with a pose edit. Everything lands in "
                    "--out with a manifest.json.")
    p.add_argument("--out", default="demo_out", help="output folder (default: demo_out)")
    p.add_argument("--size", type=int, default=512, help="render size in pixels (default 512)")
    p.add_argument("--seed", type=int, default=0, help="seed of every random choice (default 0)")
    p.add_argument("--quick", action="store_true", help="smallest settings (for smoke tests)")
    p.add_argument("--stages", nargs="*", default=None,
                   help="run only these stages (default: all available)")
    p.set_defaults(func=run)


def run(args) -> int:
    from rich.console import Console

    from sculptjax.demo.run import run_demo
    from sculptjax.errors import InputError

    if args.size < 16 or args.size > 4096:
        raise InputError(f"--size must be between 16 and 4096, got {args.size}")
    console = Console()
    ctx = run_demo(args.out, size=args.size, seed=args.seed, quick=args.quick, stages=args.stages,
                   console=console)
    console.print(f"\nwrote {len(ctx.files)} files; look at:")
    for name, path in ctx.files.items():
        if name.endswith(("sheet", "contact_sheet")) or path.endswith("manifest.json"):
            console.print(f"  {name}: {path}")
    for name, note in ctx.notes.items():
        console.print(f"  {name}: {note}")
    console.print(f"  everything: {ctx.out}")
    return 0
