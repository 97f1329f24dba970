"""The editor's refresh time and the automatic rig's time on the demo creature.

Refresh = one UI change to a new coarse render: ``EditorApp.dispatch`` of a pose edit (a new
angle each call) on the demo creature (about 10k faces) at 512x512, which applies the whole edit
list (bone-heat weights, LBS) and renders RGB + control depth for the panel; likewise a rigid
rotation. The breakdown times the two halves (with the bone-heat weights that every pose refresh
recomputes) and the 3-D view's mesh update (the GLB that viser sends). The target is a refresh
within 1.5 s on a 2-core CPU. The rig row is ``auto_rig`` on the same creature
(``benchmarks/rig.py``). Medians after a warm-up call (compilation).

    python -m benchmarks.editor [--repeats 5] [--size 512]
"""

from __future__ import annotations

import argparse
import itertools
import os
import tempfile

import numpy as np

from benchmarks.rig import time_rig
from benchmarks.timing import interleaved_median_times
from sculptjax.deform import bone_heat_weights
from sculptjax.demo import build_demo_asset
from sculptjax.editor import EditorApp, append_edit, initial_state, set_joint_rotation
from sculptjax.editor.preview import apply_document, render_preview
from sculptjax.io.meshes import mesh_to_trimesh


def time_refresh(repeats: int = 5, size: int = 512) -> dict:
    """Median seconds of a pose refresh, a rotate refresh and their parts."""
    a = build_demo_asset()
    app = EditorApp(initial_state(a.mesh, a.skeleton, source="demo"), tempfile.mkdtemp(), size=size)
    angles = itertools.count(1)
    degrees = itertools.count(1)

    base = app.state  # each timed change starts from the same edit list (no growing history)

    def pose():
        app.state = base
        app.dispatch(set_joint_rotation, "left_shoulder", [float(next(angles)), 0.0, 0.0])

    def rotate():
        app.state = base
        app.dispatch(append_edit, {"op": "rotate", "axis": "z", "degrees": float(next(degrees))})

    posed = set_joint_rotation(base, "left_shoulder", [30.0, 0.0, 0.0])

    def apply_only():
        apply_document(posed, size)

    def weights():
        bone_heat_weights(np.asarray(a.mesh.vertices), np.asarray(a.mesh.faces), a.skeleton)

    def render_only():
        np.asarray(render_preview(app.current.result, app.current.camera, app.current.precompute).rgb)

    def view_mesh():
        mesh_to_trimesh(app.current.result.mesh).export(file_type="glb")

    names = ("refresh (pose)", "refresh (rotate)", "apply_edits (pose)", "  of which bone-heat weights",
             f"render {size} (rgb, control depth)", "3-D view mesh (GLB)")
    times = interleaved_median_times([pose, rotate, apply_only, weights, render_only, view_mesh], repeats)
    return {"faces": a.mesh.num_faces, **dict(zip(names, times))}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--size", type=int, default=512)
    args = ap.parse_args(argv)
    r = time_refresh(args.repeats, args.size)
    print(f"editor refresh, demo creature ({r.pop('faces')} faces), {args.size}x{args.size}, "
          f"{os.cpu_count()} CPU cores, median of {args.repeats}")
    print("| step | median s |\n|---|---|")
    for k, v in r.items():
        print(f"| {k} | {v:.3f} |")
    rig = time_rig(args.repeats)
    print(f"| auto_rig (demo creature, humanoid template) | {rig['auto_rig']:.3f} |")


if __name__ == "__main__":
    main()
