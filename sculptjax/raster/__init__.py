"""Differentiable rasterizer in pure JAX: nvdiffrast's four primitives and scene rendering.

``rasterize`` -> ``Fragments`` (triangle id, barycentrics, z/w); ``interpolate`` attributes;
``texture`` lookups (nearest / bilinear / trilinear mip-mapped, clamp / repeat); ``antialias``
silhouettes with gradients to vertex positions; ``render`` a Scene into RGB, mask, depth, normals
and the depth-ControlNet conditioning map. See docs/raster.md.
"""

from sculptjax.raster.antialias import antialias, antialias_topology
from sculptjax.raster.binning import WINDOWS, RasterPlan, default_plan, raster_plan
from sculptjax.raster.interpolate import interpolate
from sculptjax.raster.rasterize import MAX_RESOLUTION, Fragments, rasterize
from sculptjax.raster.render import (RENDER_OUTPUTS, RenderPrecompute, RenderResult, control_depth_map, render,
                                     render_precompute, uv_clip_positions,
                                     write_render_outputs)
from sculptjax.raster.texture import FILTERS, WRAPS, MipStack, texture, texture_mipmaps

__all__ = [
    "rasterize", "Fragments", "MAX_RESOLUTION", "RasterPlan", "raster_plan", "default_plan", "WINDOWS",
    "interpolate", "texture", "texture_mipmaps", "MipStack", "FILTERS", "WRAPS",
    "antialias", "antialias_topology",
    "render", "render_precompute", "RenderPrecompute", "RenderResult", "RENDER_OUTPUTS", "control_depth_map",
    "uv_clip_positions", "write_render_outputs",
]
from sculptjax.raster.fit_camera import (DEFAULT_OFFSETS, FIT_FIELDS, CameraFit, CameraParams,  # noqa: E402
                                         camera_params, fit_camera, params_camera, silhouette)

__all__ += ["fit_camera", "CameraFit", "CameraParams", "camera_params", "params_camera", "silhouette",
            "FIT_FIELDS", "DEFAULT_OFFSETS"]
