"""Demo stage "reconstruct": photometric NeRF reconstruction of the demo asset, mesh exported.

The asset is rendered (albedo, white background, alpha mask) from N views on a sphere around it;
the field is trained on all but a few held-out views (``sculptjax.nerf.train_photometric``),
scored on the held-out ones (PSNR), exported to a textured mesh with ``sculptjax.extract`` and
compared to the true asset (Chamfer distance relative to its bounding radius).
"""

from __future__ import annotations

import json
import time
from typing import Dict, List, Sequence

import numpy as np

from sculptjax.core.camera import Camera
from sculptjax.core.mesh import Mesh

__all__ = ["run", "view_cameras", "render_mesh_views", "reconstruct_asset"]


def view_cameras(n: int, size: int, *, distance: float = 2.6, fovy: float = 32.0, seed: int = 0,
                 elevation_range=(-20.0, 60.0)) -> List[Camera]:
    """n cameras looking at the origin, azimuths on a golden-angle spiral, elevations stratified."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    azi = (k * 137.50776 + rng.uniform(0, 360)) % 360.0 - 180.0
    lo, hi = elevation_range
    ele = lo + (hi - lo) * (k + rng.uniform(0, 1, n)) / n
    rng.shuffle(ele)
    return [Camera.from_spherical(float(e), float(a), distance, fovy, width=size) for e, a in zip(ele, azi)]


def render_mesh_views(mesh: Mesh, cameras: Sequence[Camera]):
    """Albedo renders (N, H, W, 3) on white and masks (N, H, W) of a textured mesh.

    Rendered with ``sculptjax.raster.render`` (albedo shading) 2x2 supersampled, so that the
    masks (coverage) and colours are anti-aliased like a photo.
    """
    return _render_raster(mesh, cameras)


def _render_raster(mesh: Mesh, cameras, ss: int = 2):
    import jax
    import jax.numpy as jnp

    from sculptjax.core.scene import Scene
    from sculptjax.raster import render, render_precompute

    big = [c.resized(c.width * ss, c.height * ss) for c in cameras]
    h, w = cameras[0].height, cameras[0].width
    batched = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *big)
    scene = Scene.create([mesh], big[0], background=np.ones((h * ss, w * ss, 3), np.float32))
    pre = render_precompute(scene, batched)
    imgs, masks = [], []
    for i in range(0, len(big), 8):   # 8 views per call: bounded memory, one compilation
        sl = jax.tree_util.tree_map(lambda x: x[i:i + 8], batched)
        if sl.fx.shape[0] < 8:         # pad the last call to the same shape
            n = sl.fx.shape[0]
            sl = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], 8 - n, 0)]), sl)
        res = render(scene, sl, shading="albedo", precomputed=pre)
        imgs.append(np.asarray(res.rgb, np.float32))
        masks.append(np.asarray(res.mask, np.float32))
    rgb = np.concatenate(imgs)[:len(big)].reshape(len(big), h, ss, w, ss, 3).mean((2, 4))
    m = np.concatenate(masks)[:len(big)].reshape(len(big), h, ss, w, ss).mean((2, 4))
    return rgb, m


def reconstruct_asset(mesh: Mesh, *, n_views: int = 40, n_held_out: int = 4, size: int = 64,
                      cfg=None, progress: bool = True, extract_resolution: int = 128,
                      texture_size: int = 512, seed: int = 0, textured: bool = True, iso_threshold=25.0) -> dict:
    """Render, train, score and extract. Returns a dict of metrics, the state and the mesh."""
    import jax

    from sculptjax.extract import (ExtractOptions, Field, IsosurfaceOptions, extract_isosurface,
                                   extract_textured_mesh)
    from sculptjax.extract.bake import BakeOptions
    from sculptjax.geometry import chamfer_distance
    from sculptjax.nerf.config import PhotometricConfig
    from sculptjax.nerf.field import make_field_fn
    from sculptjax.nerf.photometric import psnr, render_eval, train_photometric

    cfg = cfg or PhotometricConfig(seed=seed)
    cams = view_cameras(n_views + n_held_out, size, seed=seed)
    t0 = time.perf_counter()
    images, masks = render_mesh_views(mesh, cams)
    t_gt = time.perf_counter() - t0
    train_c, test_c = cams[:n_views], cams[n_views:]
    t1 = time.perf_counter()
    state, grid, hist = train_photometric(cfg, images[:n_views], masks[:n_views], train_c, progress=progress)
    t_train = time.perf_counter() - t1
    ev = render_eval(state.params, cfg, test_c, grid)
    test_psnr = [psnr(ev["rgb"][i], images[n_views + i]) for i in range(n_held_out)]
    fcfg = cfg.field.field_config()
    r = fcfg.radius
    field = Field(make_field_fn(fcfg), state.params, np.array([[-r] * 3, [r] * 3], np.float32))
    t2 = time.perf_counter()
    opts = ExtractOptions(isosurface=IsosurfaceOptions(resolution=extract_resolution, threshold=iso_threshold),
                          bake=BakeOptions(texture_size=texture_size))
    if textured:
        geo = extract_textured_mesh(field, opts).mesh
    else:
        geo = extract_isosurface(field, opts.isosurface).mesh
    t_extract = time.perf_counter() - t2
    dist = chamfer_distance(geo.vertices, geo.faces, mesh.vertices, mesh.faces, num_samples=100_000, seed=seed)
    cd = {"a_to_b": dist.a_to_b, "b_to_a": dist.b_to_a, "chamfer": dist.symmetric}
    verts = np.asarray(mesh.vertices)
    bound_r = float(np.linalg.norm(verts - 0.5 * (verts.min(0) + verts.max(0)), axis=1).max())
    metrics = {
        "views_train": n_views, "views_held_out": n_held_out, "size": size, "steps": cfg.steps,
        "psnr_held_out": float(np.mean(test_psnr)), "psnr_per_view": test_psnr,
        "chamfer": cd["chamfer"], "chamfer_rel": cd["chamfer"] / bound_r, "chamfer_dirs": cd,
        "bounding_radius": bound_r, "faces": int(geo.num_faces),
        "seconds_gt_render": t_gt, "seconds_train": t_train, "seconds_extract": t_extract,
        "backend": jax.default_backend(),
    }
    return {"metrics": metrics, "state": state, "grid": grid, "mesh": geo, "history": hist,
            "eval": ev, "images": images, "masks": masks, "cameras": cams}


def run(ctx) -> Dict[str, str]:
    """Demo hook: reconstruct the demo asset photometrically and export the mesh."""
    from sculptjax.extract import export_mesh
    from sculptjax.io.atomic import atomic_path
    from sculptjax.io.images import save_image
    from sculptjax.nerf.config import PhotometricConfig

    if ctx.quick:
        cfg = PhotometricConfig(seed=ctx.seed, steps=60, rays_per_step=1024, num_samples=32,
                                num_importance=16, scan_chunk=30, occupancy_every=30)
        out = reconstruct_asset(ctx.asset.mesh, n_views=8, n_held_out=1, size=32, cfg=cfg, progress=False,
                                extract_resolution=64, texture_size=128, seed=ctx.seed,
                                iso_threshold="auto")   # 60 steps: densities still below 25
    else:
        out = reconstruct_asset(ctx.asset.mesh, n_views=40, n_held_out=4, size=64, seed=ctx.seed)
    files = {}
    files.update({f"reconstruct_{k}": v for k, v in
                  export_mesh(out["mesh"], ctx.path("reconstruct"), name="reconstruction").items()})
    n = out["metrics"]["views_train"]
    side = np.concatenate([out["images"][n], np.asarray(out["eval"]["rgb"][0])], axis=1)
    files["reconstruct_heldout"] = str(save_image(ctx.path("reconstruct", "held_out_gt_vs_nerf.png"), side))
    mpath = ctx.path("reconstruct", "metrics.json")
    with atomic_path(mpath) as tmp:
        tmp.write_text(json.dumps(out["metrics"], indent=1))
    files["reconstruct_metrics"] = str(mpath)
    m = out["metrics"]
    ctx.notes["reconstruct"] = (f"held-out PSNR {m['psnr_held_out']:.2f} dB, Chamfer {100 * m['chamfer_rel']:.2f}% "
                                f"of the bounding radius, train {m['seconds_train']:.0f} s")
    return files
