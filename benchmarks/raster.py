"""Rendering speed, side by side in one run: sculptjax.raster vs pyrender (OSMesa), embree (trimesh)
and Mitsuba 3 (llvm_ad_rgb).

    PYOPENGL_PLATFORM=osmesa python -m benchmarks.raster [--sizes 512 1024] [--reps 7] [--count 160]

Workload: depth + mask + textured RGB (unlit albedo, bilinear; ``render(...,
outputs=('rgb', 'mask', 'depth'))``, what pyrender returns) of a bumpy UV sphere of
4*count^2 (101k for count=160) triangles with a 1024^2 texture, from the official reference view
(elevation 0, azimuth 0, distance 3.8, fovy 20), and a 1024^2 rasterization in UV space (the
texture-baking case). Each render size runs twice with the same work on both sides: both sides
of every triangle (``rasterize``'s default; pyrender with SKIP_CULL_FACES; the ray casters), and
back faces culled (pyrender's default for the single-sided material the official code renders;
``cull_backfaces=True``); on a closed mesh both give the same image. Every renderer gets two
warm-up calls, then the renderers are timed in round-robin order (so that load on the machine
hits all of them alike), each timed call right after SETTLE untimed calls of the same renderer
(``benchmarks.timing.interleaved_median_times``): the peers' worker threads keep
spinning after they return (embree's, Mitsuba's, llvmpipe's), and on 2 cores whatever ran next
was timed against them; ours measured 42 ms right after embree, 33 after Mitsuba, 25 after
itself at 512^2, and pyrender 32.8 after us against 29.9 after itself. One untimed call is not
enough after embree (512^2): ours 30.9 / 20.1 / 17.3 ms after 1 / 3 / 6 untimed
calls of itself, pyrender 31.6 / 26.4 / 26.9; 3 brings both to what they measure in a loop. The table shows medians
in milliseconds and each peer's time divided by ours (> 1: we are faster). Peers that are not
installed are reported and skipped. Finally it shows the compile counter of ``render`` while
the camera and the vertex positions change (it must not grow).
"""

from __future__ import annotations

import argparse
import os
import tempfile

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM-19.so")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import trimesh  # noqa: E402

from sculptjax.core import Camera, Mesh, Scene  # noqa: E402
from sculptjax.raster import rasterize, raster_plan, render, render_precompute, uv_clip_positions  # noqa: E402
from sculptjax.raster.render import _render_jit  # noqa: E402

from benchmarks.timing import interleaved_median_times  # noqa: E402


# --------------------------------------------------------------------------- workload
def bumpy_sphere(count: int, tex_size: int = 1024, seed: int = 0):
    m = trimesh.creation.uv_sphere(radius=0.6, count=[count, count])
    v = m.vertices
    r = 1.0 + 0.04 * np.sin(7 * v[:, 0] / 0.6) * np.cos(5 * v[:, 1] / 0.6)
    v = v * r[:, None]
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    uv = np.stack([np.arctan2(n[:, 1], n[:, 0]) / (2 * np.pi) + 0.5, 1 - np.arccos(np.clip(n[:, 2], -1, 1)) / np.pi], 1)
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:tex_size, 0:tex_size]
    checker = (((yy // 64) + (xx // 64)) % 2).astype(np.float32)
    tex = np.stack([0.3 + 0.6 * checker, 0.5 * np.ones_like(checker), 0.9 - 0.6 * checker], -1)
    tex = np.clip(tex + 0.05 * rng.standard_normal(tex.shape), 0, 1).astype(np.float32)
    return v.astype(np.float32), m.faces.astype(np.int32), uv.astype(np.float32), tex


# untimed calls of a renderer before each timed one (see the module notes)
SETTLE = 3


# --------------------------------------------------------------------------- renderers
# what pyrender gives too (colour and depth, the mask from depth): no normals, no control depth
BENCH_OUTPUTS = ("rgb", "mask", "depth")


def ours_render(v, f, uv, tex, cam, cull=False):
    mesh = Mesh.create(v, f, uvs=uv, uv_faces=f, texture=tex)
    scene = Scene.create([mesh], cam)
    pre = render_precompute(scene, cull_backfaces=cull)

    def run():
        r = render(scene, shading="albedo", antialias=False, precomputed=pre, cull_backfaces=cull,
                   outputs=BENCH_OUTPUTS)
        jax.block_until_ready((r.rgb, r.depth, r.mask))
    return run, scene, pre


def seamless_corner_uvs(uv, f):
    """Per-corner UVs (3F, 2) and faces (F, 3) with the seam triangles unwrapped (u + 1 on their
    low corners), as a real atlas would have them: the UV-space workload."""
    c = uv[f].copy()
    wide = c[..., 0].max(1) - c[..., 0].min(1) > 0.5
    low = wide[:, None] & (c[..., 0] < 0.5)
    c[..., 0] += low
    # A pole corner takes the mean u of the face's other corners (no fan across the atlas).
    pole = (c[..., 1] < 1e-6) | (c[..., 1] > 1 - 1e-6)
    others = np.where(pole, 0.0, c[..., 0]).sum(1) / np.maximum((~pole).sum(1), 1)
    c[..., 0] = np.where(pole, others[:, None], c[..., 0])
    return c.reshape(-1, 2), np.arange(3 * len(f), dtype=np.int32).reshape(-1, 3)


def ours_uv(uv, f, size):
    uv, f = seamless_corner_uvs(uv, f)
    pos = uv_clip_positions(uv)
    fj = jnp.asarray(f)
    plan = raster_plan(pos, fj, size)

    def run():
        fr = rasterize(pos, fj, size, plan=plan)
        jax.block_until_ready((fr.tri_id, fr.bary))
    return run


def pyrender_setup(v, f, uv, tex, cam=None, uv_space=False, size=512, cull=False):
    import pyrender
    from PIL import Image

    img = Image.fromarray((tex * 255).astype(np.uint8))
    if uv_space:
        uv, f = seamless_corner_uvs(uv, f)
        verts = np.concatenate([2 * uv - 1, np.zeros((len(uv), 1), np.float32)], 1)
        tm = trimesh.Trimesh(verts, f, process=False)
        mesh = pyrender.Mesh.from_trimesh(tm, smooth=False)
        camera = pyrender.OrthographicCamera(xmag=1.0, ymag=1.0, znear=0.05, zfar=10.0)
        pose = np.eye(4)
        pose[2, 3] = 1.0
        w = h = size
    else:
        visual = trimesh.visual.TextureVisuals(uv=uv, image=img)
        tm = trimesh.Trimesh(v, f, visual=visual, process=False)
        mesh = pyrender.Mesh.from_trimesh(tm)
        camera = pyrender.PerspectiveCamera(yfov=np.deg2rad(float(cam.fovy)), znear=float(cam.near),
                                            zfar=float(cam.far), aspectRatio=1.0)
        pose = np.asarray(cam.camera_to_world, np.float64)
        w, h = cam.width, cam.height
    scene = pyrender.Scene(bg_color=[0, 0, 0, 0], ambient_light=[1.0, 1.0, 1.0])
    scene.add(mesh)
    scene.add(camera, pose=pose)
    r = pyrender.OffscreenRenderer(w, h)
    # pyrender culls back faces of single-sided materials (its default); SKIP_CULL_FACES renders
    # both sides, as rasterize does by default
    flags = pyrender.RenderFlags.FLAT | (0 if cull else pyrender.RenderFlags.SKIP_CULL_FACES)

    def run():
        color, depth = r.render(scene, flags=flags)
        mask = depth > 0
        return color, depth, mask
    return run, r


def embree_setup(v, f, uv, tex, cam=None, uv_space=False, size=512):
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    if uv_space:
        uv, f = seamless_corner_uvs(uv, f)
        verts = np.concatenate([2 * uv - 1, np.zeros((len(uv), 1), np.float32)], 1)
        tm = trimesh.Trimesh(verts, f, process=False)
        j, i = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5)
        org = np.stack([2 * j / size - 1, 1 - 2 * i / size, np.ones_like(j)], -1).reshape(-1, 3)
        dirs = np.tile([0.0, 0.0, -1.0], (org.shape[0], 1))
        centre = fwd = None
    else:
        tm = trimesh.Trimesh(v, f, process=False)
        c2w = np.asarray(cam.camera_to_world, np.float64)
        centre, fwd = c2w[:3, 3], -c2w[:3, 2]
        fx, fy, cx, cy = (float(getattr(cam, k)) for k in ("fx", "fy", "cx", "cy"))
        j, i = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
        d = np.stack([(j - cx) / fx, -(i - cy) / fy, -np.ones_like(j)], -1).reshape(-1, 3) @ c2w[:3, :3].T
        dirs = d / np.linalg.norm(d, axis=1, keepdims=True)
        org = np.tile(centre, (dirs.shape[0], 1))
    caster = RayMeshIntersector(tm)
    th, tw = tex.shape[:2]

    def run():
        loc, ri, ti = caster.intersects_location(org, dirs, multiple_hits=False)
        if uv_space:
            return ri, ti
        depth = np.zeros(org.shape[0], np.float32)
        depth[ri] = (loc - centre) @ fwd
        # Textured RGB: barycentrics of the hit, uv, nearest-texel lookup (cheaper than bilinear).
        bary = trimesh.triangles.points_to_barycentric(tm.triangles[ti], loc)
        uvh = np.einsum("nk,nkc->nc", bary, uv[f[ti]])
        x = np.clip((uvh[:, 0] * tw).astype(np.int64), 0, tw - 1)
        y = np.clip(((1 - uvh[:, 1]) * th).astype(np.int64), 0, th - 1)
        rgb = np.zeros((org.shape[0], 3), np.float32)
        rgb[ri] = tex[y, x]
        return rgb, depth, depth > 0
    return run


def mitsuba_setup(v, f, cam):
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    tmp = tempfile.mkdtemp()
    ply = os.path.join(tmp, "mesh.ply")
    trimesh.Trimesh(v, f, process=False).export(ply)
    c2w = np.asarray(cam.camera_to_world, np.float64)
    origin, target = c2w[:3, 3], c2w[:3, 3] - c2w[:3, 2]
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "aov", "aovs": "dd.y:depth"},
        "sensor": {"type": "perspective", "fov": float(cam.fovy), "fov_axis": "y",
                   "to_world": mi.ScalarTransform4f().look_at(origin=origin.tolist(), target=target.tolist(),
                                                              up=c2w[:3, 1].tolist()),
                   "film": {"type": "hdrfilm", "width": cam.width, "height": cam.height,
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "mesh": {"type": "ply", "filename": ply},
    })

    def run():
        return np.asarray(mi.render(scene, spp=1))
    return run


# --------------------------------------------------------------------------- main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[512, 1024])
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--count", type=int, default=160, help="UV sphere resolution (faces = 4 count^2)")
    ap.add_argument("--uv-size", type=int, default=1024)
    args = ap.parse_args(argv)

    v, f, uv, tex = bumpy_sphere(args.count)
    print(f"mesh: {len(f)} triangles, texture {tex.shape[1]}x{tex.shape[0]}; jax {jax.__version__} "
          f"on {jax.devices()[0].device_kind}, {os.cpu_count()} CPU cores")
    rows = []
    workloads = [(f"render {s}x{s}, both sides", s, False) for s in args.sizes]
    workloads += [(f"render {s}x{s}, back faces culled", s, True) for s in args.sizes]
    workloads.append((f"uv-space rasterize {args.uv_size}x{args.uv_size}", None, False))
    for title, size, cull in workloads:
        runners = {}
        if size is not None and cull:  # pyrender's default; ray casters see both sides
            cam = Camera.from_spherical(0.0, 0.0, 3.8, 20.0, width=size)
            runners["sculptjax"], _, _ = ours_render(v, f, uv, tex, cam, cull=True)
            peers = {"pyrender/OSMesa": lambda: pyrender_setup(v, f, uv, tex, cam, cull=True)[0]}
        elif size is not None:
            cam = Camera.from_spherical(0.0, 0.0, 3.8, 20.0, width=size)
            runners["sculptjax"], _, _ = ours_render(v, f, uv, tex, cam)
            peers = {"pyrender/OSMesa": lambda: pyrender_setup(v, f, uv, tex, cam)[0],
                     "embree (trimesh)": lambda: embree_setup(v, f, uv, tex, cam),
                     "mitsuba llvm (depth only)": lambda: mitsuba_setup(v, f, cam)}
        else:
            runners["sculptjax"] = ours_uv(uv, f, args.uv_size)
            peers = {"pyrender/OSMesa": lambda: pyrender_setup(v, f, uv, tex, uv_space=True, size=args.uv_size)[0],
                     "embree (trimesh)": lambda: embree_setup(v, f, uv, tex, uv_space=True, size=args.uv_size)}
        for name, make in peers.items():
            try:
                runners[name] = make()
            except Exception as e:  # a peer that is not installed or fails to start is reported
                print(f"  [{title}] {name}: unavailable ({type(e).__name__}: {e})")
        for run in runners.values():  # warm-up (and compilation)
            run()
            run()
        names = list(runners)
        secs = interleaved_median_times([runners[k] for k in names], args.reps, settle=SETTLE)
        med = {k: 1e3 * t for k, t in zip(names, secs)}
        for k in runners:
            rows.append((title, k, med[k], med[k] / med["sculptjax"]))

    print(f"\n{'workload':44s} {'renderer':28s} {'median ms':>10s} {'peer/ours':>10s}")
    for title, k, ms, ratio in rows:
        print(f"{title:44s} {k:28s} {ms:10.1f} {'' if k == 'sculptjax' else f'{ratio:10.2f}'}")

    # Compile counter: new cameras and moved vertices reuse the compiled renderer.
    size = args.sizes[0]
    cam = Camera.from_spherical(0.0, 0.0, 3.8, 20.0, width=size)
    _, scene, pre = ours_render(v, f, uv, tex, cam)
    render(scene, precomputed=pre, antialias=False).rgb.block_until_ready()
    n0 = _render_jit._cache_size()
    rng = np.random.default_rng(1)
    for k in range(5):
        c = Camera.from_spherical(float(rng.uniform(-10, 30)), float(rng.uniform(-40, 40)),
                                  float(rng.uniform(3.6, 4.0)), 20.0, width=size)
        moved = scene.objects[0].mesh.replace(vertices=scene.objects[0].mesh.vertices * (1 + 0.01 * k))
        sc = Scene.create([moved], c)
        r = render(sc, precomputed=pre, antialias=False)
        r.rgb.block_until_ready()
    print(f"\ncompile counter of render over 5 new cameras + moved vertices: {n0} -> "
          f"{_render_jit._cache_size()} (unchanged means no re-compilation)")


if __name__ == "__main__":
    main()
