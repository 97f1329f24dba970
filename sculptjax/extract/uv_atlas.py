"""UV parameterisation with xatlas (as threestudio's exporter does), options exposed.

xatlas cuts the mesh into charts, flattens each and packs them into the unit square. It returns
a new vertex list split along the seams (``vmapping`` maps each new vertex to an input vertex),
the faces in that new list, and a UV per new vertex. We keep the input vertices and faces and
store the atlas as per-corner UVs: ``uvs`` = xatlas' UVs (T, 2), ``uv_faces`` = xatlas' faces
(F, 3), so ``mesh.faces == vmapping[uv_faces]`` face for face.

UV convention: OBJ / ``core.Mesh`` (v = 0 is the bottom image row). xatlas' UVs are normalised by
the atlas size; which image row v = 0 lands on is immaterial because the bake rasterizes in the
same UV space it later samples from.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sculptjax.core.mesh import Mesh
from sculptjax.errors import InputError, NumericalError

__all__ = ["ChartOptions", "PackOptions", "uv_atlas"]


@dataclasses.dataclass(frozen=True)
class ChartOptions:
    """xatlas chart segmentation options (defaults are xatlas' own).

    max_chart_area / max_boundary_length: 0 = unlimited. The weights trade chart count against
    distortion: normal_deviation, roundness, straightness, normal_seam, texture_seam;
    max_cost: stop growing a chart above this cost (lower = more, flatter charts);
    max_iterations: chart-growing refinement passes; fix_winding: flip inconsistent faces.
    """

    max_chart_area: float = 0.0
    max_boundary_length: float = 0.0
    normal_deviation_weight: float = 2.0
    roundness_weight: float = 0.01
    straightness_weight: float = 6.0
    normal_seam_weight: float = 4.0
    texture_seam_weight: float = 0.5
    max_cost: float = 2.0
    max_iterations: int = 1
    fix_winding: bool = False


@dataclasses.dataclass(frozen=True)
class PackOptions:
    """xatlas packing options.

    resolution: atlas size in texels the packer aims at (set it to the texture size, so
        ``padding`` is in texture texels); 0 lets xatlas choose from texels_per_unit.
    padding: gutter in texels between charts (the bake also dilates into it).
    texels_per_unit: texel density; 0 = derived from resolution.
    bilinear: leave a one-texel border for bilinear filtering; block_align: align charts to
    4x4 blocks; brute_force: slower, tighter packing; max_chart_size: 0 = unlimited;
    rotate_charts / rotate_charts_to_axis: allow rotations while packing.
    """

    resolution: int = 1024
    padding: int = 4
    texels_per_unit: float = 0.0
    bilinear: bool = True
    block_align: bool = False
    brute_force: bool = False
    max_chart_size: int = 0
    rotate_charts: bool = True
    rotate_charts_to_axis: bool = True


def _xatlas_options(chart: ChartOptions, pack: PackOptions):
    import xatlas

    co = xatlas.ChartOptions()
    for f in dataclasses.fields(chart):
        setattr(co, f.name, getattr(chart, f.name))
    po = xatlas.PackOptions()
    names = {"block_align": "blockAlign", "brute_force": "bruteForce"}
    for f in dataclasses.fields(pack):
        setattr(po, names.get(f.name, f.name), getattr(pack, f.name))
    return co, po


def uv_atlas(mesh: Mesh, chart: ChartOptions = ChartOptions(), pack: PackOptions = PackOptions()) -> Mesh:
    """Per-corner UVs for ``mesh`` from xatlas; the vertices and faces are kept unchanged.

    Args:
        mesh: (V, 3) vertices, (F, 3) faces.
        chart, pack: xatlas options (see ChartOptions, PackOptions).
    Returns:
        The mesh with ``uvs`` (T, 2) in [0, 1] and ``uv_faces`` (F, 3); texture unchanged.
    """
    import xatlas

    v = np.asarray(mesh.vertices, np.float32)
    f = np.asarray(mesh.faces, np.uint32)
    if len(f) == 0:
        raise InputError("cannot build a UV atlas for a mesh without faces")
    if pack.resolution < 0 or pack.padding < 0:
        raise InputError(f"pack resolution and padding must be >= 0, got {pack.resolution}, {pack.padding}")
    co, po = _xatlas_options(chart, pack)
    atlas = xatlas.Atlas()
    atlas.add_mesh(v, f)
    atlas.generate(co, po)
    vmapping, indices, uvs = atlas[0]
    indices = np.asarray(indices, np.int64)
    if indices.shape != f.shape or not np.array_equal(np.asarray(vmapping)[indices], f.astype(np.int64)):
        raise NumericalError(
            f"xatlas returned {indices.shape[0]} faces that do not match the input's {f.shape[0]} "
            f"face for face; the mesh may have degenerate or duplicate faces: clean it first")
    uvs = np.asarray(uvs, np.float32)
    return Mesh.create(
        mesh.vertices, mesh.faces, uvs=uvs, uv_faces=indices, texture=mesh.texture,
        vertex_colors=mesh.vertex_colors)
