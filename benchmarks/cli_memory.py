"""Peak memory and wall time of `sculptjax rig` and `sculptjax segment` against their size knobs.

Each command runs in a fresh process under GNU time (``/usr/bin/time -v``): its maximum resident
set size and elapsed time, Python start-up and imports included, as a user sees them. Workloads:
``rig`` on the demo creature (10,212 faces, humanoid template), closed (ray-parity inside test)
and with three faces removed (open: the winding-number test), at several ``--voxel-resolution``;
``segment`` (classical method, no SAM folder) on square PNGs of a disc, at several megapixels.
These figures set ``rig --voxel-resolution``'s maximum and ``segment --max-megapixels``'s
default, and the costs their ``--help`` states.
Run: ``python -m benchmarks.cli_memory [--voxel-resolutions 96,192,256] [--megapixels 4,16,36]``.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import List, Tuple


def measure(argv: List[str], hf_cache: Path) -> Tuple[float, float]:
    """(peak resident GiB, wall seconds) of ``python -m sculptjax.cli ARGV`` under /usr/bin/time -v,
    with ``hf_cache`` as the Hugging Face cache (an empty one: segment takes the classical method)."""
    env = dict(os.environ, HF_HUB_OFFLINE="1", HF_HUB_CACHE=str(hf_cache))
    proc = subprocess.run(["/usr/bin/time", "-v", sys.executable, "-m", "sculptjax.cli", *argv],
                          capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"sculptjax {' '.join(argv)} failed:\n{proc.stderr[-2000:]}")
    rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", proc.stderr).group(1))
    wall = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): ([\d:.]+)", proc.stderr).group(1)
    secs = sum(float(x) * 60 ** i for i, x in enumerate(reversed(wall.split(":"))))
    return rss / 2 ** 20, secs


def _meshes(folder: Path) -> Tuple[Path, Path]:
    import trimesh

    from sculptjax.demo.asset import build_demo_asset
    from sculptjax.io.meshes import save_mesh

    closed = save_mesh(build_demo_asset(texture_size=16, background_size=16).mesh, folder / "creature.obj")
    tm = trimesh.load(str(closed), process=False, force="mesh")
    tm.update_faces([i for i in range(len(tm.faces)) if i not in (5, 500, 900)])
    tm.export(folder / "open.obj")
    return Path(closed), folder / "open.obj"


def _disc_png(path: Path, megapixels: float) -> Path:
    import numpy as np
    from PIL import Image

    side = int((megapixels * 1e6) ** 0.5)
    yy, xx = np.ogrid[:side, :side]
    img = np.full((side, side, 3), 230, np.uint8)
    img[(xx - side / 2) ** 2 + (yy - side / 2) ** 2 < (side / 4) ** 2] = (50, 80, 150)
    Image.fromarray(img).save(path, compress_level=1)
    return path


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--voxel-resolutions", default="96,192,256")
    ap.add_argument("--megapixels", default="4,16,36")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        closed, opened = _meshes(d)
        print("| command | size | peak GiB | wall s |\n|---|---|---|---|")
        for r in (int(v) for v in args.voxel_resolutions.split(",")):
            for name, mesh in (("closed", closed), ("open", opened)):
                gib, s = measure(["rig", str(mesh), "--out", str(d / "s.json"), "--template", "humanoid",
                                  "--voxel-resolution", str(r)], d / "hf")
                print(f"| rig ({name} mesh) | {r} voxels | {gib:.2f} | {s:.0f} |")
        for mp in (float(v) for v in args.megapixels.split(",")):
            img = _disc_png(d / f"disc{mp:g}.png", mp)
            gib, s = measure(["segment", str(img), "--out", str(d / f"seg{mp:g}"), "--max-megapixels", "1e9"], d / "hf")
            print(f"| segment (classical) | {mp:g} MP | {gib:.2f} | {s:.0f} |")


if __name__ == "__main__":
    main()
