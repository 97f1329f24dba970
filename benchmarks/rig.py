"""Automatic rigging of the demo creature: the whole ``auto_rig`` and its stages, in one run.

Workload: the demo creature (10,212 faces), humanoid template, voxel_resolution 96 (the
default). The stages are timed in turn, round after round (``interleaved_median_times``):
the inside test by ray parity (what a closed mesh gets) against the generalised winding number
at every voxel (what an open mesh gets, the sign test of the project's voxelizer), the 3-D
thinning, the graph (tree, pruning, branches) and the whole ``auto_rig``. ``time_rig`` returns
the medians so that other benchmarks (the editor's) can report the rig time.
Run: ``python -m benchmarks.rig [--repeats 5]``.
"""

from __future__ import annotations

import argparse
from typing import Dict

import numpy as np
from benchmarks.timing import interleaved_median_times

from sculptjax.deform.rig import auto_rig
from sculptjax.deform.rig.skeleton_graph import branch_graph, prune_spurs, voxel_tree
from sculptjax.deform.rig.voxel_skeleton import skeleton_voxels, voxel_interior
from sculptjax.demo.asset import build_demo_asset


def time_rig(repeats: int = 5, *, voxel_resolution: int = 96, template: str = "humanoid") -> Dict[str, float]:
    """Median seconds of ``auto_rig`` on the demo creature and of its stages (module docstring)."""
    mesh = build_demo_asset(texture_size=16, background_size=16).mesh
    V, F = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    interior = voxel_interior(V, F, voxel_resolution, inside_test="parity")
    ijk = skeleton_voxels(interior)
    pts = interior.centres(ijk)
    radii = interior.distance[tuple(ijk.T)]
    fns = {
        "auto_rig": lambda: auto_rig(mesh, template, voxel_resolution=voxel_resolution),
        "inside_parity": lambda: voxel_interior(V, F, voxel_resolution, inside_test="parity"),
        "inside_winding_number": lambda: voxel_interior(V, F, voxel_resolution, inside_test="winding_number"),
        "thinning": lambda: skeleton_voxels(interior),
        "graph": lambda: branch_graph(prune_spurs(voxel_tree(ijk, pts, radii))),
    }
    times = interleaved_median_times(list(fns.values()), repeats)
    return dict(zip(fns, times))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--voxel-resolution", type=int, default=96)
    args = ap.parse_args(argv)
    t = time_rig(args.repeats, voxel_resolution=args.voxel_resolution)
    print(f"auto_rig on the demo creature (humanoid, voxel_resolution {args.voxel_resolution}), "
          f"medians of {args.repeats}\n")
    print("| stage | ms |\n|---|---|")
    for k, v in t.items():
        print(f"| {k} | {1e3 * v:.0f} |")
    print(f"\nwinding number / ray parity inside test: {t['inside_winding_number'] / t['inside_parity']:.1f}x")


if __name__ == "__main__":
    main()
