"""`sculptjax extract`: a field checkpoint or a mesh -> textured mesh (OBJ+MTL+PNG, GLB)."""

from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser(
        "extract", help="extract a textured mesh from a field checkpoint or a mesh (voxel route)",
        description="Turn a radiance-field checkpoint (once the NeRF stage provides its loader) or "
                    "a mesh file (voxelized into a density field first) into a textured mesh: "
                    "density grid, marching cubes (coarse-to-fine), clean-up, xatlas UVs, texture "
                    "bake. Writes OUT/mesh.obj (+ .mtl, .png), OUT/mesh.glb and OUT/extract.json. "
                    "Settings: ExtractOptions keys, e.g. isosurface.resolution=256 "
                    "isosurface.threshold=auto bake.texture_size=2048 voxel_resolution=128.")
    p.add_argument("source", metavar="MESH_OR_CHECKPOINT", help="mesh file or field checkpoint")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--config", default=None, help="YAML file of ExtractOptions")
    p.add_argument("--name", default="mesh", help="output file stem (default: mesh)")
    p.add_argument("--formats", default="obj,glb", help="comma-separated: obj, glb, gltf, ply (default obj,glb)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE",
                   help="config overrides, right after the source (or anywhere with --set)")
    p.add_argument("--set", nargs="+", action="extend", default=[], metavar="KEY=VALUE", dest="set_overrides",
                   help="more config overrides (may follow other options)")
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    import time
    from pathlib import Path

    import numpy as np
    from rich.console import Console

    from sculptjax.config import config_to_dict, load_config
    from sculptjax.extract.export import check_export_options, export_mesh
    from sculptjax.extract.pipeline import ExtractOptions, extract_textured_mesh
    from sculptjax.extract.sources import load_field
    from sculptjax.io.atomic import atomic_output_set, atomic_path, check_output_dir, relocate_paths

    console = Console(stderr=True)
    opts = load_config(ExtractOptions, args.config, list(args.overrides) + list(args.set_overrides))
    formats = tuple(f.strip() for f in args.formats.split(",") if f.strip())
    check_export_options(args.name, formats)
    out = check_output_dir(args.out)
    t0 = time.perf_counter()
    field, kind = load_field(args.source, opts)
    t_load = time.perf_counter() - t0
    res = extract_textured_mesh(field, opts, progress=not args.no_progress)
    t0 = time.perf_counter()
    with atomic_output_set(out) as stage:
        paths = export_mesh(res.mesh, stage, name=args.name, formats=formats)
        timings = {"load": t_load, **res.timings, "export": time.perf_counter() - t0}
        paths = relocate_paths(paths, stage, out)
        report = {"source": str(args.source), "loader": kind, "level": res.isosurface.level,
                  "density_range": list(res.isosurface.density_range),
                  "bbox": np.asarray(res.isosurface.bbox).tolist(), "vertices": res.mesh.num_vertices,
                  "faces": res.mesh.num_faces, "texture": list(np.asarray(res.mesh.texture).shape),
                  "files": paths, "seconds": {k: round(v, 3) for k, v in timings.items()},
                  "options": config_to_dict(opts)}
        with atomic_path(Path(stage) / "extract.json") as tmp:
            tmp.write_text(json.dumps(report, indent=1))
    console.print(f"[bold]extract[/bold] ({kind}): {res.mesh.num_faces} faces, level {res.isosurface.level:.4g}")
    for k, v in timings.items():
        console.print(f"  {k:<28s}{v:8.2f} s")
    for fmt, pth in paths.items():
        console.print(f"  {fmt}: {pth}")
    return 0
