"""Demo stage: the end-to-end pipeline on the built-in pose case, photo to coarse render.

The enhancement and the metrics need SDXL / DINO / CLIP / MiDaS weights, which the demo never
downloads: the pipeline stops before the enhancement with a message naming the folders, and the
run folder keeps every stage computed so far (and its contact sheet).
"""

from __future__ import annotations

from rich.console import Console

from sculptjax.errors import MissingWeightsError

__all__ = ["run"]


def run(ctx) -> dict:
    from sculptjax.pipeline.sculpt import load_pipeline_config, sculpt
    from sculptjax.demo.builtin_cases import write_builtin_cases
    from sculptjax.sweep.cases import load_case_manifest

    size = 128 if ctx.quick else min(ctx.size, 512)
    cases = {c.category: c for c in load_case_manifest(write_builtin_cases(ctx.path("cases"), size=size))}
    case = cases["pose"]
    cfg = load_pipeline_config(None, [f"seed={ctx.seed}"])
    run_dir = ctx.path("sculpt", "creature_pose")
    try:
        res = sculpt(case.image, class_name=case.class_name, edit=case.edit, cfg=cfg, run_dir=run_dir,
                     mask=case.mask, mesh=case.mesh, skeleton=case.skeleton, background=case.background,
                     category=case.category, console=Console(stderr=True, quiet=True))
        ctx.notes["sculpt"] = f"pipeline finished; metrics {res.metrics}"
    except MissingWeightsError as e:
        first = str(e).split(";")[0]
        ctx.notes["sculpt"] = f"pipeline ran to the coarse render; stopped before enhance: {first} (see README)"
    files = {"sculpt_sheet": str(run_dir / "sheet.png"), "sculpt_manifest": str(run_dir / "manifest.json"),
             "cases": str(ctx.out / "cases" / "cases.yaml")}
    return files
