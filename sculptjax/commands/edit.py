"""`sculptjax edit MESH EDIT.yaml --out DIR`: apply an edit spec, write the edited mesh and its
coarse render with depth."""

from __future__ import annotations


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
    p.add_argument("--size", type=int, default=512, help="render side in pixels (default 512)")
    p.add_argument("--background", type=float, nargs=3, default=None, metavar=("R", "G", "B"),
                   help="background colour in [0, 1] (default black)")
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    from pathlib import Path

    import numpy as np

    from sculptjax.core import Skeleton
    from sculptjax.deform import apply_edits, load_edit_spec, spec_camera, write_edit_outputs
    from sculptjax.errors import InputError
    from sculptjax.io.atomic import atomic_path, ensure_writable_dir
    from sculptjax.io.meshes import load_mesh

    if not 1 <= args.size <= 8192:
        raise InputError(f"--size must be in 1..8192, got {args.size}")
    spec = load_edit_spec(args.spec)
    mesh = load_mesh(args.mesh)
    skeleton = None
    if args.skeleton is not None:
        sp = Path(args.skeleton)
        if not sp.is_file():
            raise InputError(f"skeleton file {sp} does not exist")
        try:
            skeleton = Skeleton.from_dict(json.loads(sp.read_text()))
        except json.JSONDecodeError as e:
            raise InputError(f"skeleton file {sp} is not valid JSON: {e}") from None
    out = ensure_writable_dir(args.out)
    cam = spec_camera(spec, args.size)
    result = apply_edits(spec, mesh, skeleton=skeleton, camera=cam)
    bg = None
    if args.background is not None:
        bg = np.broadcast_to(np.clip(np.asarray(args.background, np.float32), 0, 1), (args.size, args.size, 3)).copy()
    files, res = write_edit_outputs(result, out, cam, bg)
    with atomic_path(out / "edit_log.txt") as tmp:
        tmp.write_text("\n".join(result.log) + "\n")
    print(f"applied {len(spec.ops)} edits ({len(result.objects)} objects) -> {out}")
    for line in result.log:
        print(f"  {line}")
    for name, path in files.items():
        print(f"  {name}: {path}")
    return 0
