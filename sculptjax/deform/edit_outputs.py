"""Files of an applied edit: the coarse render of the edited scene and the merged mesh."""

from __future__ import annotations

from pathlib import Path
from typing import Dict, Optional, Tuple

from jaxtyping import Array, Float

from sculptjax.core.camera import Camera
from sculptjax.core.scene import Scene
from sculptjax.deform.edit_spec import EditResult
from sculptjax.io.meshes import save_mesh
from sculptjax.raster.render import RenderResult, render, write_render_outputs

__all__ = ["write_edit_outputs"]


def write_edit_outputs(result: EditResult, out_dir, camera: Camera,
                       background: Optional[Float[Array, "H W 3"]] = None, *,
                       stem: str = "edited") -> Tuple[Dict[str, str], RenderResult]:
    """Render ``result``'s objects from ``camera`` ('official' shading, over ``background``) and
    write rgb.png, mask.png, depth.exr, control_depth.png and the merged mesh as STEM.obj and
    STEM.glb into ``out_dir``, atomically. Returns ({name: path}, the RenderResult)."""
    out = Path(out_dir)
    scene = Scene.create(result.objects, camera, background=background)
    res = render(scene, shading="official")
    files = dict(write_render_outputs(res, out))
    merged = result.mesh
    files["mesh_obj"] = str(save_mesh(merged, out / f"{stem}.obj"))
    files["mesh_glb"] = str(save_mesh(merged, out / f"{stem}.glb"))
    return files, res
