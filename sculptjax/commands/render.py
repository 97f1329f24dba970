"""`sculptjax render`: a mesh file -> rgb.png, mask.png, depth.exr, control_depth.png."""

from __future__ import annotations

from sculptjax.cli_options import finite_float, positive_int


def add_parser(sub) -> None:
    p = sub.add_parser(
        "render", help="render a mesh from a spherical camera (rgb, mask, depth, control depth)",
        description="Render MESH (OBJ/GLB/PLY, textured or not) with the JAX rasterizer from a "
                    "camera on a sphere around the origin (elevation/azimuth in degrees, +z up, "
                    "azimuth 0 on +x). Writes OUT/rgb.png, OUT/mask.png, OUT/depth.exr (camera-space "
                    "z, 0 on background) and OUT/control_depth.png (normalised inverse depth, the "
                    "depth-ControlNet input). Defaults are the official reference view.")
    p.add_argument("mesh", metavar="MESH", help="mesh file")
    p.add_argument("--elevation", type=finite_float(), default=0.0, help="degrees (default 0)")
    p.add_argument("--azimuth", type=finite_float(), default=0.0, help="degrees (default 0)")
    p.add_argument("--distance", type=finite_float(0, lo_open=True), default=3.8,
                   help="camera distance (default 3.8)")
    p.add_argument("--fovy", type=finite_float(0, 180, lo_open=True, hi_open=True), default=20.0,
                   help="vertical field of view, degrees (default 20)")
    p.add_argument("--size", type=positive_int(1, 8192), default=512, help="image side in pixels (default 512)")
    p.add_argument("--shading", choices=("albedo", "official"), default="official",
                   help="albedo (unlit texture) or official (ambient 0.1 + point light at the camera)")
    p.add_argument("--background", type=finite_float(0, 1), nargs=3, default=None, metavar=("R", "G", "B"),
                   help="background colour in [0, 1] (default black)")
    p.add_argument("--no-antialias", action="store_true", help="skip silhouette antialiasing")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=run)


def run(args) -> int:
    import numpy as np

    from sculptjax.core import Camera, Scene
    from sculptjax.io.atomic import atomic_output_set, check_output_dir, relocate_paths
    from sculptjax.io.meshes import load_mesh
    from sculptjax.raster.render import render, write_render_outputs

    mesh = load_mesh(args.mesh)
    out = check_output_dir(args.out)
    cam = Camera.from_spherical(args.elevation, args.azimuth, args.distance, args.fovy, width=args.size)
    bg = None
    if args.background is not None:
        bg = np.broadcast_to(np.asarray(args.background, np.float32), (args.size, args.size, 3)).copy()
    scene = Scene.create([mesh], cam, background=bg)
    res = render(scene, shading=args.shading, antialias=not args.no_antialias)
    with atomic_output_set(out) as stage:
        paths = relocate_paths(write_render_outputs(res, stage), stage, out)
    covered = float(np.asarray(res.mask).mean())
    print(f"rendered {mesh.num_faces} faces at {args.size}x{args.size} "
          f"(object covers {100 * covered:.1f} % of the image) -> {out}")
    for name, path in paths.items():
        print(f"  {name}: {path}")
    return 0
