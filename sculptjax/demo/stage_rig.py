"""Demo stage "rig": automatic rigging of the reconstructed mesh, and a pose edit made from it.

The mesh that the reconstruct stage wrote (reconstruct/reconstruction.obj) is rigged with the
humanoid template (``sculptjax.deform.auto_rig``; generic names if the template does not match
its limbs, noted in the manifest), and so is the true demo creature for comparison. A pose edit
written against the rig's joint names (rig/pose_edit.yaml: raise the left arm, bend its elbow) is
applied to the reconstruction. Writes rig/{reconstruction_skeleton.json, creature_skeleton.json,
pose_edit.yaml, posed.obj, posed.glb, rgb.png, mask.png, depth.exr, control_depth.png,
contact_sheet.png}; the sheet shows the reconstruction with its skeleton drawn over it from the
reference view, and the posed reconstruction.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Dict

import numpy as np

from sculptjax.errors import InputError

__all__ = ["run", "pose_edit_yaml"]


def pose_edit_yaml(skeleton) -> str:
    """The demo's pose edit for a rig: raise the left arm (humanoid names), else the limb with
    the largest +y reach (generic names)."""
    if {"left_shoulder", "left_elbow"} <= set(skeleton.names):
        ops = [("left_shoulder", (70, 0, 0)), ("left_elbow", (45, 0, 0))]
    else:
        pos = np.asarray(skeleton.positions)
        leaves = [j for j in range(skeleton.num_joints) if j not in skeleton.parents]
        tip = max(leaves, key=lambda j: pos[j, 1])
        ops = [(skeleton.names[max(skeleton.parents[tip], 0)], (60, 0, 0))]
    lines = ["# Pose edit written by the demo's rig stage against the automatic skeleton's joint names.",
             "# Euler XYZ degrees in the joint's rest frame (identity axes: world axes).", "edits:"]
    lines += [f"  - {{op: pose, joint: {j}, rotate_deg: [{a}, {b}, {c}]}}" for j, (a, b, c) in ops]
    return "\n".join(lines) + "\n"


def _rig(mesh, note_key, ctx):
    from sculptjax.deform import auto_rig

    try:
        sk = auto_rig(mesh, "humanoid")
        ctx.notes[note_key] = f"humanoid template, {sk.num_joints} joints"
    except InputError as e:
        sk = auto_rig(mesh)
        ctx.notes[note_key] = f"generic names, {sk.num_joints} joints (humanoid template: {e})"
    return sk


def _draw_skeleton(rgb: np.ndarray, skeleton, camera) -> np.ndarray:
    from PIL import Image, ImageDraw

    im = Image.fromarray((np.clip(rgb, 0, 1) * 255).astype(np.uint8))
    draw = ImageDraw.Draw(im)
    px, _ = camera.project(skeleton.positions)
    px = np.asarray(px, np.float64)
    r = max(2, rgb.shape[0] // 128)
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            draw.line([tuple(px[p]), tuple(px[j])], fill=(40, 220, 255), width=max(1, r // 2))
    for j in range(skeleton.num_joints):
        x, y = px[j]
        draw.ellipse([x - r, y - r, x + r, y + r], fill=(255, 255, 255), outline=(0, 0, 0))
    return np.asarray(im, np.float32) / 255.0


def _reconstruction_path(ctx) -> Path:
    p = Path(ctx.files.get("reconstruct_obj", ctx.out / "reconstruct" / "reconstruction.obj"))
    if not p.is_file():
        raise InputError(f"the rig stage needs the reconstruct stage's mesh {p}; "
                         "run the demo with the reconstruct stage (e.g. --stages reconstruct rig)")
    return p


def run(ctx) -> Dict[str, str]:
    from sculptjax.core import Scene
    from sculptjax.deform import apply_edits, parse_edit_spec
    from sculptjax.demo.asset import reference_camera
    from sculptjax.io.atomic import atomic_path
    from sculptjax.io.images import save_image
    from sculptjax.io.meshes import load_mesh, save_mesh
    from sculptjax.raster.render import render, write_render_outputs

    mesh = load_mesh(_reconstruction_path(ctx))
    files = {}
    sk = _rig(mesh, "rig_reconstruction", ctx)
    for name, skel in (("reconstruction", sk), ("creature", _rig(ctx.asset.mesh, "rig_creature", ctx))):
        path = ctx.path("rig", f"{name}_skeleton.json")
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(skel.to_dict(), indent=1))
        files[f"rig_{name}_skeleton"] = str(path)
    text = pose_edit_yaml(sk)
    spec_path = ctx.path("rig", "pose_edit.yaml")
    with atomic_path(spec_path) as tmp:
        tmp.write_text(text)
    files["rig_pose_edit"] = str(spec_path)
    spec = parse_edit_spec(text, source=str(spec_path))
    cam = reference_camera(ctx.size)
    result = apply_edits(spec, mesh, skeleton=sk, camera=cam)
    out = spec_path.parent
    posed = render(Scene.create(result.objects, cam), shading="official")
    files.update({f"rig_{k}": v for k, v in write_render_outputs(posed, out).items()})
    files["rig_posed_obj"] = str(save_mesh(result.mesh, out / "posed.obj"))
    files["rig_posed_glb"] = str(save_mesh(result.mesh, out / "posed.glb"))
    rest = render(Scene.create([mesh], cam), shading="official")
    sheet = np.concatenate([_draw_skeleton(np.asarray(rest.rgb), sk, cam), np.asarray(posed.rgb)], axis=1)
    files["rig_contact_sheet"] = str(save_image(out / "contact_sheet.png", sheet))
    ctx.notes["rig_pose"] = "; ".join(result.log)
    return files
