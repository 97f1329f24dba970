"""Demo stage "edits": one edit of each of the paper's six kinds (pose, rotation, translation,
composition, carving, serial addition) plus one ARAP drag, applied to the demo creature from the
YAML specs the package ships in configs/edits/. Writes edits/<kind>/{rgb.png, mask.png, depth.exr,
control_depth.png, edited.obj, edited.glb, edit_log.txt} and edits/contact_sheet.png
(input | each edit, labelled).
"""

from __future__ import annotations

from typing import Dict

import numpy as np

__all__ = ["run", "DEMO_EDITS"]

DEMO_EDITS = ("pose", "rotation", "translation", "composition", "carving", "serial_addition", "drag")


def _contact_sheet(tiles, labels, path):
    from PIL import Image, ImageDraw

    from sculptjax.io.images import save_image

    h, w = tiles[0].shape[:2]
    bar = max(14, h // 16)
    sheet = Image.new("RGB", (w * len(tiles), h + bar), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for k, (t, lab) in enumerate(zip(tiles, labels)):
        sheet.paste(Image.fromarray((np.clip(t, 0, 1) * 255).astype(np.uint8)), (k * w, bar))
        draw.text((k * w + 4, 2), lab, fill=(0, 0, 0))
    return save_image(path, np.asarray(sheet, np.float32) / 255.0)


def run(ctx) -> Dict[str, str]:
    from sculptjax.config import packaged_config_dir
    from sculptjax.core import Scene
    from sculptjax.deform import apply_edits, load_edit_spec, spec_camera, write_edit_outputs
    from sculptjax.demo.asset import reference_camera
    from sculptjax.io.atomic import atomic_path
    from sculptjax.raster.render import render

    size = ctx.size
    bg = np.asarray(ctx.asset.background, np.float32)
    if bg.shape[:2] != (size, size):
        from PIL import Image

        bg = np.asarray(Image.fromarray((np.clip(bg, 0, 1) * 255).astype(np.uint8)).resize(
            (size, size), Image.BILINEAR), np.float32) / 255.0
    cam0 = reference_camera(size)
    base = render(Scene.create([ctx.asset.mesh], cam0, background=bg), shading="official")
    tiles, labels, files = [np.asarray(base.rgb)], ["input"], {}
    edits = packaged_config_dir("edits")
    for name in DEMO_EDITS:
        spec = load_edit_spec(edits / f"{name}.yaml")
        cam = spec_camera(spec, size)
        result = apply_edits(spec, ctx.asset.mesh, skeleton=ctx.asset.skeleton, camera=cam)
        out = ctx.path("edits", name, "x").parent
        written, res = write_edit_outputs(result, out, cam, bg)
        with atomic_path(out / "edit_log.txt") as tmp:
            tmp.write_text("\n".join(result.log) + "\n")
        files.update({f"edits_{name}_{k}": v for k, v in written.items()})
        tiles.append(np.asarray(res.rgb))
        labels.append(name)
        ctx.notes[f"edit_{name}"] = "; ".join(result.log)
    files["edits_contact_sheet"] = str(_contact_sheet(tiles, labels, ctx.path("edits", "contact_sheet.png")))
    return files
