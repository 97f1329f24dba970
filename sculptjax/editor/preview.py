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
from sculptjax.deform.edit_spec import EditResult, apply_edits, parse_edit_spec, spec_camera
from sculptjax.editor.state import EditorState, document_spec
from sculptjax.raster.render import RenderPrecompute, RenderResult, render, render_precompute

__all__ = ["Preview", "PLAN_HEADROOM", "apply_document", "check_spec_applies", "topology_key", "render_preview",
           "panel_image", "preview", "preview_vertices"]

# Raster-plan headroom of the editor's renders: one plan (one compiled rasterizer) serves every
# pose and rigid edit of a topology; a triangle count past it spills to a slower pass, never lost.
PLAN_HEADROOM = 2.0


class Preview(NamedTuple):
    """result: the edited objects and posed skeleton; camera: the photo camera at the panel size;
    render: its coarse render; panel: (H, 2W, 3) uint8, RGB left and control depth right;
    precompute / topology: the render's reusable data and the topology it was made for."""

    result: EditResult
    camera: Camera
    render: Optional[RenderResult]
    panel: Optional[UInt8[np.ndarray, "H W2 3"]]
    precompute: Optional[RenderPrecompute] = None
    topology: Optional[str] = None


def apply_document(state: EditorState, size: int = 512) -> tuple:
    """(EditResult, Camera): the document's edits applied to the input mesh, as ``sculptjax edit``."""
    spec = document_spec(state.doc)
    cam = spec_camera(spec, size)
    return apply_edits(spec, state.mesh, skeleton=state.doc.skeleton, camera=cam), cam


def check_spec_applies(state: EditorState, text: str, source: str, base_dir=None) -> None:
    """Apply an edit-spec YAML, as written, to the input mesh and skeleton; its SculptError (a zero
    rotation axis, a region with no vertex, a zero scale) names ``source:line`` of that text."""
    spec = parse_edit_spec(text, source=source, base_dir=base_dir, allow_empty=True)
    apply_edits(spec, state.mesh, skeleton=state.doc.skeleton, camera=spec_camera(spec, 64))


def topology_key(result: EditResult, camera: Camera) -> str:
    """What a render precompute depends on besides positions: faces per object and image size."""
    import hashlib

    h = hashlib.sha1(f"{camera.height}x{camera.width}".encode())
    for o in result.objects:
        h.update(np.asarray(o.mesh.faces, np.int32).tobytes())
        h.update(str(o.mesh.vertices.shape).encode())
    return h.hexdigest()


def render_preview(result: EditResult, camera: Camera,
                   precompute: Optional[RenderPrecompute] = None) -> RenderResult:
    """Coarse render of the edited objects from the photo camera (the ``edit`` command's shading)."""
    return render(Scene.create(result.objects, camera), shading="official", precomputed=precompute)


def panel_image(res: RenderResult) -> UInt8[np.ndarray, "H W2 3"]:
    """RGB and control depth side by side, as 8-bit RGB."""
    rgb = np.clip(np.asarray(res.rgb, np.float32), 0.0, 1.0)
    depth = np.clip(np.asarray(res.control_depth, np.float32), 0.0, 1.0)
    both = np.concatenate([rgb, np.repeat(depth[..., None], 3, axis=-1)], axis=1)
    return (both * 255.0 + 0.5).astype(np.uint8)


def preview(state: EditorState, size: int = 512, with_render: bool = True,
            previous: Optional[Preview] = None) -> Preview:
    """Apply the document and (optionally) render the panel; raises the spec's SculptError.

    ``previous``: the last preview; its render precompute is reused when the topology is the same,
    so edits that move vertices or objects do not compile the rasterizer again.
    """
    result, cam = apply_document(state, size)
    if not with_render:
        return Preview(result, cam, None, None)
    key = topology_key(result, cam)
    if previous is not None and previous.topology == key and previous.precompute is not None:
        pc = previous.precompute
    else:
        pc = render_precompute(Scene.create(result.objects, cam), headroom=PLAN_HEADROOM)
    res = render_preview(result, cam, pc)
    return Preview(result, cam, res, panel_image(res), pc, key)


def preview_vertices(p: Preview) -> Float[np.ndarray, "V 3"]:
    """World-space vertices of all objects merged (what ``sculptjax edit`` saves)."""
    return np.asarray(p.result.mesh.vertices)
