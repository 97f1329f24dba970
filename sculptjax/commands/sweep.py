"""`sculptjax sweep SWEEP.yaml`: run a resumable sweep of pipeline configs over benchmark cases."""

from __future__ import annotations

from sculptjax.cli_options import add_precision_option


def add_parser(sub) -> None:
    p = sub.add_parser(
        "sweep", help="run a resumable sweep over cases and config overrides",
        description="Run every (case, override set) of a sweep file (configs/sweeps/*.yaml). "
                    "Each run lands in RUN_ROOT/<run_id>/ with result.json; completed runs are "
                    "recognised by their content hash and skipped with --resume; a failed run is "
                    "recorded and the others go on. Results gather into results.csv, table1.md, "
                    "table1.tex and one plot per swept knob.")
    p.add_argument("sweep", help="sweep YAML file")
    p.add_argument("overrides", nargs="*", help="key=value overrides applied to every run")
    p.add_argument("--resume", action="store_true", help="continue a sweep already in the run root")
    p.add_argument("--executor", choices=["local", "ray"], default=None,
                   help="override the sweep file's executor")
    p.add_argument("--address", default=None, help="Ray cluster address to join (ray executor)")
    p.add_argument("--run-root", default=None, help="override the sweep file's run_root")
    p.add_argument("--run-fn", default=None, help=argparse_suppress())
    add_precision_option(p, None, "every run's networks (the override precision=P; a sweep file may also sweep "
                         "precision)")
    p.set_defaults(func=run)


def argparse_suppress():
    import argparse

    return argparse.SUPPRESS


def run(args) -> int:
    from rich.console import Console

    from sculptjax.config import parse_overrides
    from sculptjax.sweep.runner import DEFAULT_RUN_FN, run_sweep
    from sculptjax.sweep.spec import load_sweep

    overrides = list(args.overrides) + ([] if args.precision is None else [f"precision={args.precision}"])
    spec = load_sweep(args.sweep, parse_overrides(overrides))
    console = Console(stderr=True)
    results = run_sweep(spec, resume=args.resume, executor=args.executor, address=args.address,
                        run_fn=args.run_fn or DEFAULT_RUN_FN, run_root=args.run_root, console=console)
    failed = [r for r in results if r["status"] != "ok"]
    root = args.run_root or spec.run_root
    print(f"{len(results)} runs, {len(failed)} failed; results in {root}/results.csv and {root}/table1.md")
    for r in failed:
        print(f"  failed {r['run_id']}: {r['error']}")
    return 0
