"""The whole extraction in one call: field -> isosurface -> UV atlas -> baked texture.

``ExtractOptions`` is also the config schema of ``sculptjax extract`` (``configs/extract.yaml``,
``key=value`` overrides through ``sculptjax.config.load_config``).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Dict

import jax

from sculptjax.core.mesh import Mesh
from sculptjax.extract.bake import BakeOptions, bake_texture
from sculptjax.extract.field import Field
from sculptjax.extract.isosurface import IsosurfaceOptions, IsosurfaceResult, extract_isosurface
from sculptjax.extract.uv_atlas import ChartOptions, PackOptions, uv_atlas

__all__ = ["ExtractOptions", "ExtractResult", "extract_textured_mesh"]


@dataclasses.dataclass(frozen=True)
class ExtractOptions:
    """All extraction settings (threestudio exporter defaults; official run: resolution 128).

    isosurface / chart / pack / bake: see IsosurfaceOptions, ChartOptions, PackOptions,
    BakeOptions. ``pack.resolution`` 0 means "the bake's texture size".
    voxel_resolution: SDF grid size when the input is a mesh (the voxel route).
    seed: PRNG seed of the bake refinement's random views.
    """

    isosurface: IsosurfaceOptions = dataclasses.field(default_factory=IsosurfaceOptions)
    chart: ChartOptions = dataclasses.field(default_factory=ChartOptions)
    pack: PackOptions = dataclasses.field(default_factory=lambda: PackOptions(resolution=0))
    bake: BakeOptions = dataclasses.field(default_factory=BakeOptions)
    voxel_resolution: int = 128
    seed: int = 0


@dataclasses.dataclass(frozen=True)
class ExtractResult:
    """mesh: the textured Mesh; isosurface: how it was cut; timings: seconds per stage."""

    mesh: Mesh
    isosurface: IsosurfaceResult
    timings: Dict[str, float]


def extract_textured_mesh(field: Field, options: ExtractOptions = ExtractOptions(), *,
                          progress: bool = False) -> ExtractResult:
    """Field -> textured Mesh (isosurface, xatlas atlas, baked albedo), with per-stage timings."""
    iso = extract_isosurface(field, options.isosurface, progress=progress)
    timings = {f"isosurface.{k}": v for k, v in iso.timings.items()}
    pack = options.pack
    if pack.resolution == 0:
        pack = dataclasses.replace(pack, resolution=options.bake.texture_size)
    t0 = time.perf_counter()
    mesh = uv_atlas(iso.mesh, options.chart, pack)
    timings["uv_atlas"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    mesh = bake_texture(mesh, field, options.bake, key=jax.random.PRNGKey(options.seed))
    jax.block_until_ready(mesh.texture)
    timings["bake"] = time.perf_counter() - t0
    return ExtractResult(mesh, iso, timings)
