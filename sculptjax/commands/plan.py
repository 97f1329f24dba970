"""`sculptjax plan`: the memory of every stage at its real size, planned without weights."""

from __future__ import annotations

from sculptjax.cli_options import positive_int


def add_parser(sub) -> None:
    from sculptjax.pipeline.plan_stages import PLAN_GROUPS
    from sculptjax.precision import PRECISION_NAMES

    p = sub.add_parser(
        "plan", help="plan each stage's device memory at its real size (no weights needed)",
        description="Compile each stage's own program on abstract parameters (built from the model "
                    "folders' configs when present, else the official configs shipped with sculptjax) "
                    "and print XLA's memory analysis: parameter, argument, temporary, output bytes and "
                    "the peak, in GiB. Nothing is allocated and no weights are read; compiling the SDXL "
                    "programs at 1024² takes minutes on a CPU. The figures are the compiling backend's "
                    "(docs/precision.md, 'Memory plan'); bf16 and fp16 plans on the CPU are compiled as an "
                    "accelerator runs them (no float32 copies of the weights hoisted out of the loops).")
    p.add_argument("--config", default=None, help="pipeline YAML (default: schema defaults)")
    p.add_argument("--precision", default="auto", choices=PRECISION_NAMES,
                   help="auto (bf16 on a GPU or TPU, fp32 on the CPU), fp32, bf16 or fp16")
    p.add_argument("--size", type=positive_int(64), default=None,
                   help="the enhancement's square size (default enhance.size, 1024)")
    p.add_argument("--stages", nargs="+", default=None, choices=PLAN_GROUPS, help="plan only these groups")
    p.add_argument("--grid", type=positive_int(1), default=4,
                   help="the knob grid K planned beside one setting (default 4; 1: one setting only)")
    p.add_argument("--json", default=None, metavar="PATH", help="also write the plans as JSON")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="pipeline config overrides")
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    import sys
    from pathlib import Path

    import jax

    from sculptjax.errors import InputError
    from sculptjax.io.atomic import atomic_path, check_output_dir
    from sculptjax.pipeline.memory_plan import plan_table, plans_json
    from sculptjax.pipeline.plan_stages import plan_flow
    from sculptjax.pipeline.sculpt import load_pipeline_config
    from sculptjax.precision import resolve_precision

    cfg = load_pipeline_config(args.config, list(args.overrides))
    if args.json:  # before minutes of compiling, not after
        if Path(args.json).is_dir():
            raise InputError(f"--json {args.json} is a folder; give a file name")
        check_output_dir(Path(args.json).absolute().parent)
    prec = resolve_precision(args.precision)
    backend = jax.default_backend()
    plans = plan_flow(cfg, prec, args.size, only=args.stages, grid=args.grid,
                      progress=lambda line: print(line, file=sys.stderr, flush=True))
    print(f"memory plan, {prec.name}, enhancement at {args.size or cfg.enhance.size}², "
          f"compiled for {backend} ({jax.devices()[0].device_kind})")
    print(plan_table(plans))
    if args.json:
        out = Path(args.json)
        with atomic_path(out) as tmp:
            tmp.write_text(json.dumps(plans_json(plans, backend=backend, size=args.size or cfg.enhance.size),
                                      indent=1) + "\n")
        print(f"wrote {out}")
    return 0
