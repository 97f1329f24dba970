"""Compile time of the rasterizer's programs on XLA:CPU (render, its gradient, rasterize).

    python -m benchmarks.raster_compile [--configs r64_albedo_aa grad64_official_aa ...] [--reps 1]
                                        [--pipelines default no-fusion-emitters cheap cheap-no-fe]

Every configuration is a one-object scene (a trimesh icosphere with vertex colours) rendered
through the public API inside ``jax.jit`` with a fixed ``render_precompute``, so the program
compiled is the one ``render`` compiles for those options. The table shows, per configuration,
the median wall and CPU (process) seconds of ``lowered.compile()``, the number of fusions and
while loops of the compiled program, and the median time of one call of it. CPU seconds are
the steadier figure on a shared machine: XLA compiles kernels on several threads, and wall time
follows whatever else runs. ``--pipelines`` compiles each configuration under several XLA:CPU
option sets (``PIPELINES``) in the same process, one row each, so they are compared under the same
load; the default is XLA's default pipeline alone.
"""

from __future__ import annotations

import argparse
import re
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
import trimesh

from sculptjax.core import Camera, Mesh, Scene, SceneObject, sample_spherical_cameras
from sculptjax.raster import RENDER_OUTPUTS, rasterize, render, render_precompute

# name: (program, options); sub is the icosphere subdivision, batch the number of views
CONFIGS = {
    "r64_albedo_aa": ("render", dict(res=64)),
    "r64_albedo_noaa": ("render", dict(res=64, antialias=False)),
    "r64_official_aa": ("render", dict(res=64, shading="official")),
    "r64_mask": ("render", dict(res=64, outputs=("mask",), antialias=False)),
    "r96_albedo_aa_b3": ("render", dict(res=96, batch=3)),
    "r96_official_aa_b3": ("render", dict(res=96, batch=3, shading="official")),
    "r96_official_s4": ("render", dict(res=96, sub=4, shading="official")),
    "r64_cull_official": ("render", dict(res=64, shading="official", cull_backfaces=True)),
    "grad64_official_aa": ("grad", dict(res=64, shading="official")),
    "grad64_official_noaa": ("grad", dict(res=64, shading="official", antialias=False)),
    "ras64": ("rasterize", dict(res=64)),
    "ras96_b3": ("rasterize", dict(res=96, batch=3)),
    "ras64_cull_db": ("rasterize", dict(res=64, cull_backfaces=True, derivatives=True)),
}

# name: XLA:CPU compile options (None: the default pipeline); "cheap" is `make test`'s pipeline less
# its fusion flag, "cheap-no-fe" all of it (tests/conftest.py)
PIPELINES = {
    "default": None,
    "no-fusion-emitters": {"xla_cpu_use_fusion_emitters": False},
    "cheap": {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True},
    "cheap-no-fe": {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True,
                    "xla_cpu_use_fusion_emitters": False},
}


def _scene(sub: int, res: int, batch: int):
    m = trimesh.creation.icosphere(subdivisions=sub, radius=0.6)
    colours = np.random.default_rng(0).uniform(0.2, 1.0, (len(m.vertices), 3)).astype(np.float32)
    mesh = Mesh.create(m.vertices, m.faces, vertex_colors=colours)
    cam = Camera.from_spherical(20.0, 30.0, 3.0, 40.0, width=res)
    t = jnp.eye(4, dtype=jnp.float32).at[:3, 3].set(jnp.array([0.1, 0.05, 0.0]))
    scene = Scene.create([SceneObject(mesh, t)], cam)
    if batch > 1:
        cam, _ = sample_spherical_cameras(jax.random.PRNGKey(0), batch, distance_range=(2.5, 3.5),
                                          fovy_range=(35.0, 45.0), width=res)
    return scene, cam


def _with_vertices(scene: Scene, verts) -> Scene:
    o = scene.objects[0]
    return scene.replace(objects=(o.replace(mesh=o.mesh.replace(vertices=verts)),))


def program(kind: str, opts: dict):
    """(jitted function, its arguments) of one configuration."""
    opts = dict(opts)
    res, sub, batch = opts.pop("res"), opts.pop("sub", 3), opts.pop("batch", 1)
    scene, cam = _scene(sub, res, batch)
    cull = opts.get("cull_backfaces", False)
    pre = render_precompute(scene, cam, cull_backfaces=cull)
    if kind == "render":
        opts.setdefault("outputs", RENDER_OUTPUTS)
        return jax.jit(lambda s, c: render(s, c, precomputed=pre, **opts)), (scene, cam)
    if kind == "grad":
        def loss(v, s, c):
            out = render(_with_vertices(s, v), c, precomputed=pre, **opts)
            return jnp.sum(out.rgb ** 2) + jnp.sum(out.depth)
        return jax.jit(jax.grad(loss)), (scene.objects[0].mesh.vertices, scene, cam)
    if kind == "rasterize":
        pos = (jax.vmap(lambda c: c.to_clip(scene.objects[0].world_mesh().vertices))(cam) if batch > 1
               else cam.to_clip(scene.objects[0].world_mesh().vertices))
        return jax.jit(lambda p: rasterize(p, pre.faces, res, plan=pre.plan, **opts)), (pos,)
    raise ValueError(kind)


def measure(name: str, reps: int, calls: int, pipeline: str = "default") -> dict:
    kind, opts = CONFIGS[name]
    options = PIPELINES[pipeline]
    wall, cpu = [], []
    for _ in range(reps):
        f, args = program(kind, opts)
        lowered = f.lower(*args)
        t0, p0 = time.perf_counter(), time.process_time()
        compiled = lowered.compile(compiler_options=options) if options else lowered.compile()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - p0)
    jax.block_until_ready(compiled(*args))
    run = []
    for _ in range(calls):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        run.append(time.perf_counter() - t0)
    text = compiled.as_text()
    return dict(wall=statistics.median(wall), cpu=statistics.median(cpu), fusions=len(re.findall(r" fusion\(", text)),
                whiles=len(re.findall(r" while\(", text)), run_ms=1e3 * statistics.median(run))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    ap.add_argument("--reps", type=int, default=1, help="compiles per configuration (median)")
    ap.add_argument("--calls", type=int, default=5, help="timed calls of each compiled program (median)")
    ap.add_argument("--pipelines", nargs="+", default=["default"], choices=list(PIPELINES),
                    help="XLA:CPU option sets to compile each configuration under (one row each)")
    args = ap.parse_args(argv)
    print(f"{'configuration':22s} {'pipeline':19s} {'wall s':>7s} {'cpu s':>7s} {'fusions':>8s} {'whiles':>7s} "
          f"{'call ms':>8s}")
    for name in args.configs:
        for pipeline in args.pipelines:
            r = measure(name, args.reps, args.calls, pipeline)
            print(f"{name:22s} {pipeline:19s} {r['wall']:7.2f} {r['cpu']:7.2f} {r['fusions']:8d} {r['whiles']:7d} "
                  f"{r['run_ms']:8.2f}", flush=True)


if __name__ == "__main__":
    main()
