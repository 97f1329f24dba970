"""`sculptjax rig MESH --out SKELETON.json [--template humanoid|quadruped]`: automatic rigging."""

from __future__ import annotations


# peak memory and wall time of `sculptjax rig --template humanoid` on the demo creature (10k
# faces; 2 shared cores, start-up included; python -m benchmarks.cli_memory): the voxel work
# grows with the cube of the resolution, and an open mesh's winding-number inside test is slower
MAX_VOXEL_RESOLUTION = 256
VOXEL_COST = {96: "0.4 GB, 26 s", 192: "0.5 GB, 48 s", 256: "0.6 GB, 61 s (an open mesh: 0.7 GB, 4 min)"}


def add_parser(sub) -> None:
    from sculptjax.cli_options import positive_int
    from sculptjax.deform.rig import RIG_TEMPLATES

    p = sub.add_parser(
        "rig", help="automatic skeleton of a closed mesh (curve skeleton by voxel thinning)",
        description="Voxelize the inside of MESH, thin it to a curve skeleton, prune short spurs and "
                    "place joints at branch points, limb ends and bends; write the skeleton JSON "
                    "(names, parents, rest_transforms) that `sculptjax edit --skeleton` reads. "
                    "With --template the limbs are matched to a humanoid or quadruped and the joints "
                    "get its names (pelvis, spine, chest, neck, head, left_shoulder, left_elbow, "
                    "left_wrist, left_hip, left_knee, left_ankle, ...; left is world +y for a "
                    "humanoid facing the reference camera on +x); else generic names "
                    "(root, branch1_joint1, ...).")
    p.add_argument("mesh", metavar="MESH", help="closed mesh file (OBJ/GLB/GLTF/PLY)")
    p.add_argument("--out", required=True, metavar="SKELETON.json", help="output skeleton JSON file")
    p.add_argument("--template", choices=RIG_TEMPLATES, default=None,
                   help="name the joints after a template (default: generic names)")
    p.add_argument("--voxel-resolution", type=positive_int(16, MAX_VOXEL_RESOLUTION), default=96, metavar="N",
                   help=f"voxels along the mesh's longest side, 16..{MAX_VOXEL_RESOLUTION} (default 96). Memory "
                        "and time grow with its cube; on the demo creature (10k faces, 2 cores) "
                        + "; ".join(f"{n}: {cost}" for n, cost in VOXEL_COST.items()))
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    from pathlib import Path

    from sculptjax.deform.rig import auto_rig
    from sculptjax.errors import InputError
    from sculptjax.io.atomic import atomic_path
    from sculptjax.io.meshes import load_mesh

    out = Path(args.out)
    if out.suffix.lower() != ".json":
        raise InputError(f"--out must name a .json file, got {out}")
    if out.is_dir():
        raise InputError(f"--out {out} is a folder; give a file name such as {out / 'skeleton.json'}")
    mesh = load_mesh(args.mesh)
    sk = auto_rig(mesh, args.template, voxel_resolution=args.voxel_resolution)
    try:
        with atomic_path(out) as tmp:
            tmp.write_text(json.dumps(sk.to_dict(), indent=1))
    except OSError as e:
        raise InputError(f"cannot write {out}: {e.strerror}") from None
    leaves = sum(1 for j in range(sk.num_joints) if j not in sk.parents)
    print(f"rigged {args.mesh}: {sk.num_joints} joints, {leaves} limb ends, root {sk.names[0]} -> {out}")
    return 0
