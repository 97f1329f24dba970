"""Demo stage "extract": the voxel route round trip of the demo creature.

The asset mesh is voxelized into a density/albedo field, extracted again (isosurface, xatlas,
bake) and written as extract/creature_extracted.{obj,glb}. The contact sheet
extract/contact_sheet.png shows original (top) against re-extracted (bottom) from three views,
with a 4x close-up of the re-extracted texture across chart seams; extract/metrics.json holds the
Chamfer distance (% of the bounding radius), the albedo PSNR between the two renders, the mask
IoU and per-stage timings.
"""

from __future__ import annotations

import json
import time
from typing import Dict

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["run"]


def _label(img: np.ndarray, text: str) -> np.ndarray:
    from PIL import Image, ImageDraw

    im = Image.fromarray((np.clip(img, 0, 1) * 255).astype(np.uint8))
    ImageDraw.Draw(im).text((4, 4), text, fill=(0, 0, 0))
    return np.asarray(im, np.float32) / 255.0


def run(ctx) -> Dict[str, str]:
    """Voxelize ctx.asset.mesh, re-extract it, and write the comparison (see the module docstring)."""
    from sculptjax.core import Camera, Scene
    from sculptjax.extract import (BakeOptions, ExtractOptions, IsosurfaceOptions, export_mesh,
                                   extract_textured_mesh, voxelize)
    from sculptjax.io.atomic import atomic_path
    from sculptjax.io.images import save_image
    from sculptjax.raster import render

    mesh = ctx.asset.mesh
    res, tex, size = (40, 128, min(ctx.size, 96)) if ctx.quick else (128, 1024, ctx.size)
    timings = {}
    t0 = time.perf_counter()
    field = voxelize(mesh, resolution=res)
    timings["voxelize"] = time.perf_counter() - t0
    opts = ExtractOptions(isosurface=IsosurfaceOptions(resolution=res), bake=BakeOptions(texture_size=tex),
                          voxel_resolution=res, seed=ctx.seed)
    out = extract_textured_mesh(field, opts)
    timings.update(out.timings)
    new = out.mesh
    files = {f"extract_{k}": v for k, v in export_mesh(new, ctx.path("extract"), name="creature_extracted").items()}

    # renders: reference view and two more, original vs re-extracted, official shading
    az = jnp.asarray([0.0, 90.0, 215.0], jnp.float32)
    el = jnp.asarray([0.0, 15.0, 10.0], jnp.float32)
    cams = jax.vmap(lambda e, a: Camera.from_spherical(e, a, 3.8, 20.0, width=size))(el, az)
    rows, albedo, masks = [], [], []
    for m in (mesh, new):
        scene = Scene.create([m], Camera.from_spherical(0.0, 0.0, 3.8, 20.0, width=size))
        shaded = render(scene, cams, shading="official")
        flat = render(scene, cams, shading="albedo", antialias=False)
        white = np.where(np.asarray(shaded.mask)[..., None] > 0.5, np.asarray(shaded.rgb), 1.0)
        rows.append(white)
        albedo.append(np.asarray(flat.rgb))
        masks.append(np.asarray(flat.mask) > 0.5)
    both = masks[0] & masks[1]
    mse = float(((albedo[0] - albedo[1]) ** 2)[both].mean())
    psnr = 10.0 * np.log10(1.0 / max(mse, 1e-12))
    iou = float(both.sum() / max((masks[0] | masks[1]).sum(), 1))
    v0, f0 = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    radius = float(np.linalg.norm(v0 - 0.5 * (v0.min(0) + v0.max(0)), axis=1).max())
    from sculptjax.geometry import chamfer_distance

    cd = chamfer_distance(v0, f0, np.asarray(new.vertices), np.asarray(new.faces))
    chamfer = cd.a_to_b + cd.b_to_a

    # contact sheet: 2 rows x 3 views, then a 4x close-up of the re-extracted render's centre
    names = ["reference view", "azimuth 90", "azimuth 215"]
    top = np.concatenate([_label(rows[0][k], f"original, {names[k]}") for k in range(3)], 1)
    bottom = np.concatenate([_label(rows[1][k], f"re-extracted, {names[k]}") for k in range(3)], 1)
    c = size // 8
    crop = rows[1][0][size // 2 - c:size // 2 + c, size // 2 - c:size // 2 + c]
    close = np.repeat(np.repeat(crop, 4, 0), 4, 1)
    close = _label(close, "re-extracted, 4x close-up")
    pad = np.ones((close.shape[0], top.shape[1] - close.shape[1], 3), np.float32)
    sheet = np.concatenate([top, bottom, np.concatenate([close, pad], 1)], 0)
    files["extract_contact_sheet"] = str(save_image(ctx.path("extract", "contact_sheet.png"), sheet))
    files["extract_closeup"] = str(save_image(ctx.path("extract", "seam_closeup.png"), close))
    metrics = {"chamfer": chamfer, "chamfer_percent_of_radius": 100.0 * chamfer / radius,
               "albedo_psnr_db": psnr, "mask_iou": iou, "faces_original": mesh.num_faces,
               "faces_extracted": new.num_faces, "level": out.isosurface.level, "grid": res,
               "texture": tex, "seconds": {k: round(v, 3) for k, v in timings.items()}}
    mpath = ctx.path("extract", "metrics.json")
    with atomic_path(mpath) as tmp:
        tmp.write_text(json.dumps(metrics, indent=1))
    files["extract_metrics"] = str(mpath)
    ctx.notes["extract"] = (f"voxel round trip at {res}^3: Chamfer {100 * chamfer / radius:.3f} % of radius, "
                            f"albedo PSNR {psnr:.1f} dB, mask IoU {iou:.3f}, {sum(timings.values()):.1f} s")
    return files
