"""Shared command line of the experiment scripts: run one sweep file and print its Table 1."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(sweep_file: str, description: str, argv=None) -> int:
    from sculptjax.errors import SculptError
    from sculptjax.sweep import load_sweep, run_sweep

    p = argparse.ArgumentParser(description=description)
    p.add_argument("--weights", default=None, help="folder with the SDXL / ControlNet / refiner folders "
                                                    "(stable-diffusion-xl-base-1.0/, ...)")
    p.add_argument("--cases", default=None, help="a case manifest (default: the built-in demo cases)")
    p.add_argument("--run-root", default=None, help="where the runs go (default: the sweep file's run_root)")
    p.add_argument("--executor", choices=["local", "ray"], default=None)
    p.add_argument("--address", default=None, help="Ray cluster address")
    p.add_argument("--resume", action="store_true")
    p.add_argument("overrides", nargs="*", help="key=value overrides for every run")
    args = p.parse_args(argv)
    extra = list(args.overrides) + ([f"enhance.weights={args.weights}"] if args.weights else [])
    try:
        spec = load_sweep(REPO / "configs" / "sweeps" / sweep_file, extra)
        if args.cases:
            spec.cases = str(Path(args.cases).resolve())
        results = run_sweep(spec, resume=args.resume, executor=args.executor, address=args.address,
                            run_root=args.run_root)
    except SculptError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    root = Path(args.run_root or spec.run_root)
    print((root / "table1.md").read_text())
    failed = [r for r in results if r["status"] != "ok"]
    if failed:
        print(f"{len(failed)} of {len(results)} runs failed; first: {failed[0]['error']}")
    return 0
