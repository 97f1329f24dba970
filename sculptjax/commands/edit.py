"""`sculptjax edit MESH EDIT.yaml --out DIR`: apply an edit spec, write the edited mesh and its
coarse render with depth."""

from __future__ import annotations

from sculptjax.cli_options import finite_float, positive_int


def add_parser(sub) -> None:
    p = sub.add_parser(
        "edit", help="apply a YAML edit spec to a mesh; write the edited mesh and its coarse render",
        description="Apply the operations of EDIT.yaml (pose, rotate, translate, scale, carve, drag "
                    "(ARAP), cage, lattice, add; see configs/edits/) to MESH in order. Writes "
                    "OUT/edited.obj (all objects merged, textures packed), OUT/edited.glb, "
                    "OUT/rgb.png (official shading), OUT/mask.png, OUT/depth.exr (camera-space z), "
                    "OUT/control_depth.png and OUT/edit_log.txt. The render camera is the spec's "
                    "camera (default: the official reference view, elevation 0, azimuth 0, "
                    "distance 3.8, fovy 20).")
    p.add_argument("mesh", metavar="MESH", help="mesh file (OBJ/GLB/GLTF/PLY)")
    p.add_argument("spec", metavar="EDIT.yaml", help="edit spec")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--skeleton", default=None, help="skeleton JSON (names, parents, rest_transforms) for pose edits")
    p.add_argument("--size", type=positive_int(1, 8192), default=512, help="render side in pixels (default 512)")
    p.add_argument("--background", type=finite_float(0, 1), nargs=3, default=None, metavar=("R", "G", "B"),
                   help="background colour in [0, 1] (default black)")
    p.set_defaults(func=run)


def run(args) -> int:
    import numpy as np

    from sculptjax.core import Skeleton
    from sculptjax.deform import apply_edits, load_edit_spec, spec_camera, write_edit_outputs
    from sculptjax.io.atomic import atomic_output_set, atomic_path, check_output_dir, relocate_paths
    from sculptjax.io.meshes import load_mesh

    spec = load_edit_spec(args.spec)
    mesh = load_mesh(args.mesh)
    skeleton = Skeleton.load(args.skeleton) if args.skeleton is not None else None
    out = check_output_dir(args.out)
    cam = spec_camera(spec, args.size)
    result = apply_edits(spec, mesh, skeleton=skeleton, camera=cam)
    bg = None
    if args.background is not None:
        bg = np.broadcast_to(np.asarray(args.background, np.float32), (args.size, args.size, 3)).copy()
    with atomic_output_set(out) as stage:
        files, res = write_edit_outputs(result, stage, cam, bg)
        with atomic_path(stage / "edit_log.txt") as tmp:
            tmp.write_text("\n".join(result.log) + "\n")
    files = relocate_paths(files, stage, out)
    print(f"applied {len(spec.ops)} edits ({len(result.objects)} objects) -> {out}")
    for line in result.log:
        print(f"  {line}")
    for name, path in files.items():
        print(f"  {name}: {path}")
    return 0
