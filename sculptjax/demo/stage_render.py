"""Demo stage "render": the demo asset over its background from the reference view.

Writes render/rgb.png (official shading, antialiased), render/albedo.png, render/mask.png,
render/depth.exr (camera-space z) and render/control_depth.png into the demo output folder.
"""

from __future__ import annotations

from typing import Dict

import numpy as np

from sculptjax.core import Scene
from sculptjax.demo.asset import reference_camera
from sculptjax.io.images import save_image
from sculptjax.raster.render import render, render_precompute, write_render_outputs

__all__ = ["run"]


def run(ctx) -> Dict[str, str]:
    """Render the asset (ctx.asset) at ctx.size from ``reference_camera(ctx.size)``."""
    cam = reference_camera(ctx.size)
    bg = np.asarray(ctx.asset.background, np.float32)
    if bg.shape[:2] != (ctx.size, ctx.size):
        from PIL import Image

        bg = np.asarray(Image.fromarray((np.clip(bg, 0, 1) * 255).astype(np.uint8)).resize(
            (ctx.size, ctx.size), Image.BILINEAR), np.float32) / 255.0
    scene = Scene.create([ctx.asset.mesh], cam, background=bg)
    pre = render_precompute(scene)
    res = render(scene, shading="official", precomputed=pre)
    files = {f"render_{k}": v for k, v in write_render_outputs(res, ctx.path("render")).items()}
    albedo = render(scene, shading="albedo", precomputed=pre)
    files["render_albedo"] = str(save_image(ctx.path("render", "albedo.png"), np.asarray(albedo.rgb)))
    ctx.notes["render"] = (f"{ctx.asset.mesh.num_faces} faces, object covers "
                           f"{100 * float(np.asarray(res.mask).mean()):.1f} % of the reference view")
    return files
