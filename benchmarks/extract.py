"""Extraction, stage by stage: density grid (ours vs torch, threestudio-style chunking), marching
cubes, voxelization (ours, narrow band, vs libigl on the full grid), xatlas, and a 1024^2 bake of a
~20k-face mesh. Medians after warm-up; ratios are peer time / our time (> 1: we are faster).

    python -m benchmarks.extract [--repeats 3] [--quick]
"""

from __future__ import annotations

import argparse

import numpy as np
from benchmarks.timing import median_time


_median = median_time


def _torch_grid(resolution, chunk=1 << 18):
    """The peer: the same analytic field evaluated with torch in chunks, as threestudio's
    ``chunk_batch`` over ``isosurface_helper.grid_vertices`` does."""
    import torch

    torch.set_grad_enabled(False)
    r = resolution
    lin = torch.linspace(-1, 1, r)
    grid = torch.stack(torch.meshgrid(lin, lin, lin, indexing="ij"), -1).reshape(-1, 3)
    mix = torch.tensor([[1.0, 0.5, 0.25], [-0.5, 1.0, 0.5], [0.25, -0.5, 1.0]])
    phase = torch.tensor([0.0, 2.1, 4.2])
    out = torch.empty(grid.shape[0])
    for s in range(0, grid.shape[0], chunk):
        p = grid[s:s + chunk]
        sdf = p.norm(dim=-1) - 0.6
        x = -sdf
        dens = 50.0 * (0.5 + 0.5 * torch.sign(x) * (1 - torch.exp(-x.abs() / 0.02)))
        _alb = 0.5 + 0.4 * torch.sin(3.0 * (p @ mix) + phase)
        out[s:s + chunk] = dens
    return out.reshape(r, r, r)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="128^3 only, 512^2 bake")
    a = ap.parse_args(argv)

    import jax
    import trimesh

    from sculptjax.core import Mesh
    from sculptjax.extract import (BakeOptions, IsosurfaceOptions, PackOptions, bake_texture,
                                   evaluate_grid, extract_isosurface, marching_cubes, sphere_field,
                                   uv_atlas, voxelize)
    from sculptjax.extract.voxelize import mesh_sdf_grid

    rows = []
    field = sphere_field(radius=0.6)
    for res in ((128,) if a.quick else (128, 256)):
        ours = _median(lambda: evaluate_grid(field, res), a.repeats)
        peer = _median(lambda: _torch_grid(res), a.repeats)
        rows.append((f"density grid {res}^3", ours, "torch chunked (threestudio)", peer))
        grid = evaluate_grid(field, res)
        mc = _median(lambda: marching_cubes(grid, 25.0), a.repeats)
        rows.append((f"marching cubes {res}^3 (skimage)", mc, "", None))
        full = _median(lambda: extract_isosurface(field, IsosurfaceOptions(resolution=res)), a.repeats)
        rows.append((f"isosurface total {res}^3 (2 passes, clean)", full, "", None))

    # a ~20k-face mesh: the sphere extracted at 128, decimated to 20k faces
    iso = extract_isosurface(field, IsosurfaceOptions(resolution=128, face_budget=20000))
    mesh = iso.mesh
    size = 512 if a.quick else 1024
    t_x = _median(lambda: uv_atlas(mesh, pack=PackOptions(resolution=size)), 1)
    rows.append((f"xatlas, {mesh.num_faces} faces", t_x, "", None))
    atlas = uv_atlas(mesh, pack=PackOptions(resolution=size))
    try:
        t_b = _median(lambda: jax.block_until_ready(
            bake_texture(atlas, field, BakeOptions(texture_size=size)).texture), a.repeats)
        rows.append((f"bake {size}^2, {mesh.num_faces} faces", t_b, "", None))
    except ImportError as e:
        rows.append((f"bake {size}^2 (raster missing: {e})", float("nan"), "", None))

    # voxel route on a 20k-face sphere mesh
    tm = trimesh.creation.icosphere(subdivisions=5, radius=0.6)
    sm = Mesh.create(tm.vertices, tm.faces)
    box = np.array([[-0.7] * 3, [0.7] * 3])
    vres = 64 if a.quick else 128
    ours_v = _median(lambda: mesh_sdf_grid(sm, box, vres, beta=1.4 / (vres - 1), with_albedo=False), 1)
    peer_v = _median(lambda: mesh_sdf_grid(sm, box, vres, coarse_factor=1, sign="winding_number",
                                           with_albedo=False), 1)
    rows.append((f"voxelize SDF {vres}^3, 20k faces (narrow band)", ours_v, "libigl full grid, FWN", peer_v))

    print(f"\n{'stage':<52s}{'ours (s)':>10s}   {'peer':<30s}{'peer (s)':>10s}{'ratio':>8s}")
    for name, t, pname, pt in rows:
        ratio = f"{pt / t:8.2f}" if pt else ""
        pts = f"{pt:10.3f}" if pt else ""
        print(f"{name:<52s}{t:10.3f}   {pname:<30s}{pts:>10s}{ratio}")
    print(f"\n(jax {jax.__version__} on {jax.devices()[0].platform}; medians of {a.repeats} after warm-up; "
          f"xatlas and voxelize are single runs)")


if __name__ == "__main__":
    main()
