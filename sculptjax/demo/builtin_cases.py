"""The built-in SculptingBench-style suite, made from the demo scene (one case per category).

The "photo" of every case is the demo creature rendered from the reference view over its
procedural background; the case carries the creature's mesh (so no reconstruction weights are
needed), the exact background, and one edit spec from the package's ``configs/edits/`` per
category (``config.packaged_config_dir``). The
official SculptingBench images cannot be shipped (no licence is given for them); point a case
manifest at a local copy instead (``load_official_cases``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sculptjax.config import packaged_config_dir
from sculptjax.demo.asset import build_demo_asset, reference_camera
from sculptjax.errors import InputError
from sculptjax.sweep.cases import CATEGORIES, Case, save_case_manifest

__all__ = ["write_builtin_cases", "BUILTIN_EDITS"]

# category -> edit spec file in configs/edits/
BUILTIN_EDITS = {
    "pose": "pose.yaml",
    "rotation": "rotation.yaml",
    "translation": "translation.yaml",
    "composition": "composition.yaml",
    "carving": "carving.yaml",
    "serial_addition": "serial_addition.yaml",
}


def write_builtin_cases(out, size: int = 256) -> Path:
    """Write the demo-scene photo, mask, background, mesh and a case manifest into ``out``."""
    from sculptjax.core import Scene, SceneObject
    from sculptjax.io import save_image, save_mesh
    from sculptjax.raster import render

    out = Path(out).resolve()  # the manifest stores absolute paths
    manifest = out / "cases.yaml"
    if manifest.is_file():
        return manifest
    out.mkdir(parents=True, exist_ok=True)
    asset = build_demo_asset(background_size=size)
    cam = reference_camera(size)
    import jax.numpy as jnp

    scene = Scene.create([SceneObject(asset.mesh, jnp.eye(4, dtype=jnp.float32), "creature")], cam,
                         background=asset.background)
    res = render(scene, shading="albedo")
    save_image(out / "photo.png", np.asarray(res.rgb))
    save_image(out / "mask.png", np.asarray(res.mask))
    save_image(out / "background.png", asset.background)
    save_mesh(asset.mesh, out / "creature.glb")
    import json

    (out / "skeleton.json").write_text(json.dumps(asset.skeleton.to_dict()))
    cases = []
    edits = packaged_config_dir("edits")
    for cat in CATEGORIES:
        edit = edits / BUILTIN_EDITS[cat]
        if not edit.is_file():
            raise InputError(f"built-in case {cat!r} needs the edit spec {edit}, which is missing")
        cases.append(Case(name=f"creature_{cat}", image=str(out / "photo.png"), class_name="toy tiger",
                          edit=str(edit), category=cat, mask=str(out / "mask.png"),
                          background=str(out / "background.png"), mesh=str(out / "creature.glb"),
                          skeleton=str(out / "skeleton.json")))
    return save_case_manifest(cases, manifest)
