"""The editor's preview: the document applied to the mesh by ``apply_edits``, and the coarse
render from the photo camera (``raster.render``, official shading) that the panel shows.

The preview runs the same functions as ``sculptjax edit`` on the same parsed spec, so an exported
document reproduces it (the round trip the tests check).
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import numpy as np
from jaxtyping import Float, UInt8

from sculptjax.core.camera import Camera
from sculptjax.core.scene import Scene
from sculptjax.deform.edit_spec import EditResult, apply_edits, spec_camera
from sculptjax.editor.state import EditorState, document_spec
from sculptjax.raster.render import RenderResult, render

__all__ = ["Preview", "apply_document", "render_preview", "panel_image", "preview", "preview_vertices"]


class Preview(NamedTuple):
    """result: the edited objects and posed skeleton; camera: the photo camera at the panel size;
    render: its coarse render; panel: (H, 2W, 3) uint8, RGB left and control depth right."""

    result: EditResult
    camera: Camera
    render: Optional[RenderResult]
    panel: Optional[UInt8[np.ndarray, "H W2 3"]]


def apply_document(state: EditorState, size: int = 512) -> tuple:
    """(EditResult, Camera): the document's edits applied to the input mesh, as ``sculptjax edit``."""
    spec = document_spec(state.doc, state.source)
    cam = spec_camera(spec, size)
    return apply_edits(spec, state.mesh, skeleton=state.doc.skeleton, camera=cam), cam


def render_preview(result: EditResult, camera: Camera) -> RenderResult:
    """Coarse render of the edited objects from the photo camera (the ``edit`` command's shading)."""
    return render(Scene.create(result.objects, camera), shading="official")


def panel_image(res: RenderResult) -> UInt8[np.ndarray, "H W2 3"]:
    """RGB and control depth side by side, as 8-bit RGB."""
    rgb = np.clip(np.asarray(res.rgb, np.float32), 0.0, 1.0)
    depth = np.clip(np.asarray(res.control_depth, np.float32), 0.0, 1.0)
    both = np.concatenate([rgb, np.repeat(depth[..., None], 3, axis=-1)], axis=1)
    return (both * 255.0 + 0.5).astype(np.uint8)


def preview(state: EditorState, size: int = 512, with_render: bool = True) -> Preview:
    """Apply the document and (optionally) render the panel; raises the spec's SculptError."""
    result, cam = apply_document(state, size)
    if not with_render:
        return Preview(result, cam, None, None)
    res = render_preview(result, cam)
    return Preview(result, cam, res, panel_image(res))


def preview_vertices(p: Preview) -> Float[np.ndarray, "V 3"]:
    """World-space vertices of all objects merged (what ``sculptjax edit`` saves)."""
    return np.asarray(p.result.mesh.vertices)
