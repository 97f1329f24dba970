"""Run the demo: build the asset, write it, then run every demo stage in order.

Stages are modules ``sculptjax/demo/stage_<name>.py`` with ``run(ctx) -> {name: path}``; they are
run in the order of ``STAGES`` when present. The manifest (manifest.json) lists every file written.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import time
from pathlib import Path

from rich.console import Console

from sculptjax.demo.asset import build_demo_asset
from sculptjax.demo.context import DemoContext
from sculptjax.errors import InputError
from sculptjax.io.atomic import atomic_path, ensure_writable_dir
from sculptjax.io.images import save_image
from sculptjax.io.meshes import save_mesh

__all__ = ["run_demo", "STAGES"]

STAGES = ("render", "edits", "extract", "reconstruct", "rig", "sculpt")


def _write_asset(ctx: DemoContext) -> None:
    a = ctx.asset
    ctx.files["asset_glb"] = str(save_mesh(a.mesh, ctx.path("asset", "creature.glb")))
    ctx.files["asset_obj"] = str(save_mesh(a.mesh, ctx.path("asset", "creature.obj")))
    sk = ctx.path("asset", "skeleton.json")
    with atomic_path(sk) as tmp:
        tmp.write_text(json.dumps(a.skeleton.to_dict(), indent=1))
    ctx.files["skeleton"] = str(sk)
    ctx.files["background"] = str(save_image(ctx.path("asset", "background.png"), a.background))


def run_demo(out, *, size: int = 512, seed: int = 0, quick: bool = False, stages=None,
             console: Console | None = None) -> DemoContext:
    """Build the demo scene into ``out`` and run the demo stages; returns the context."""
    console = console or Console(stderr=True)
    unknown = sorted(set(stages or ()) - set(STAGES))
    if unknown:
        raise InputError(f"unknown demo stage(s) {', '.join(unknown)}; choose from {', '.join(STAGES)}")
    out = ensure_writable_dir(out)
    ctx = DemoContext(out=Path(out), asset=build_demo_asset(background_size=size), size=size,
                      seed=seed, quick=quick)
    t0 = time.perf_counter()
    _write_asset(ctx)
    console.print(f"[bold]asset[/bold]: {ctx.asset.mesh.num_faces} faces, "
                  f"{ctx.asset.skeleton.num_joints} joints -> {out / 'asset'}")
    # an empty list (``--stages`` with no names) writes the asset only
    for name in STAGES if stages is None else stages:
        modname = f"sculptjax.demo.stage_{name}"
        if importlib.util.find_spec(modname) is None:
            continue
        t = time.perf_counter()
        written = importlib.import_module(modname).run(ctx)
        ctx.files.update(written or {})
        console.print(f"[bold]{name}[/bold]: {len(written or {})} files in {time.perf_counter() - t:.1f} s")
    manifest = {"seed": seed, "size": size, "seconds": round(time.perf_counter() - t0, 2),
                "files": ctx.files, "notes": ctx.notes}
    with atomic_path(out / "manifest.json") as tmp:
        tmp.write_text(json.dumps(manifest, indent=1))
    ctx.files["manifest"] = str(out / "manifest.json")
    return ctx
