"""sculptjax.extract: from a field (NeRF or voxelized mesh) to a textured, exported mesh.

density grid (chunked jit) -> isosurface (marching cubes, coarse-to-fine, clean, orient,
decimate) -> UV atlas (xatlas) -> texture bake (UV-space rasterization, seam dilation, optional
optax refinement) -> export (OBJ+MTL+PNG, GLB). ``voxelize`` turns a mesh into a field.
"""

from sculptjax.extract.bake import (BakeOptions, bake_texture, dilate_texture, refine_texture,
                                    render_field_albedo, render_textured, uv_rasterize)
from sculptjax.extract.density_grid import DensityGrid, evaluate_grid, evaluate_points
from sculptjax.extract.export import export_mesh
from sculptjax.extract.field import (Field, FieldFn, make_bbox, procedural_albedo, sdf_field,
                                     sdf_to_density, sphere_field, sphere_sdf, torus_field, torus_sdf)
from sculptjax.extract.isosurface import (EmptyIsosurfaceError, IsosurfaceOptions, IsosurfaceResult,
                                          auto_threshold, decimate, extract_isosurface, marching_cubes,
                                          orient_outward, remove_small_components)
from sculptjax.extract.pipeline import ExtractOptions, ExtractResult, extract_textured_mesh
from sculptjax.extract.sources import FieldLoader, field_loaders, load_field
from sculptjax.extract.uv_atlas import ChartOptions, PackOptions, uv_atlas
from sculptjax.extract.voxelize import mesh_sdf_grid, voxelize

__all__ = [
    "BakeOptions", "bake_texture", "dilate_texture", "refine_texture", "render_field_albedo",
    "render_textured", "uv_rasterize",
    "DensityGrid", "evaluate_grid", "evaluate_points",
    "export_mesh",
    "Field", "FieldFn", "make_bbox", "procedural_albedo", "sdf_field", "sdf_to_density",
    "sphere_field", "sphere_sdf", "torus_field", "torus_sdf",
    "EmptyIsosurfaceError", "IsosurfaceOptions", "IsosurfaceResult", "auto_threshold", "decimate",
    "extract_isosurface", "marching_cubes", "orient_outward", "remove_small_components",
    "ExtractOptions", "ExtractResult", "extract_textured_mesh",
    "FieldLoader", "field_loaders", "load_field",
    "ChartOptions", "PackOptions", "uv_atlas",
    "mesh_sdf_grid", "voxelize",
]
