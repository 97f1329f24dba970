"""Isosurface: Chamfer to analytic surfaces, orientation, thresholds, clean-up, decimation."""

import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from sculptjax.extract import (EmptyIsosurfaceError, Field, IsosurfaceOptions, auto_threshold,
                               evaluate_grid, extract_isosurface, marching_cubes, orient_outward,
                               remove_small_components, sdf_to_density, sphere_field, torus_field)
from tests.extract.helpers import (point_to_mesh, sample_mesh, sphere_distance, sphere_samples,
                                   torus_distance, torus_samples)

CASES = {
    "sphere": (lambda: sphere_field(radius=0.6), 0.6, lambda p: sphere_distance(p, 0.6),
               lambda n: sphere_samples(n, 0.6)),
    "torus": (lambda: torus_field(major=0.55, minor=0.22), 0.77, lambda p: torus_distance(p, 0.55, 0.22),
              lambda n: torus_samples(n, 0.55, 0.22)),
}


@pytest.fixture(scope="module", params=sorted(CASES))
def extracted(request):
    make, radius, dist, samples = CASES[request.param]
    res = extract_isosurface(make(), IsosurfaceOptions(resolution=128))
    return request.param, res, radius, dist, samples


def test_chamfer_below_half_percent_of_bounding_radius(extracted):
    name, res, radius, dist, samples = extracted
    v, f = np.asarray(res.mesh.vertices), np.asarray(res.mesh.faces)
    to_true = dist(sample_mesh(v, f, 20000)).mean()
    to_mesh = point_to_mesh(samples(20000), v, f).mean()
    chamfer = to_true + to_mesh
    assert chamfer < 0.005 * radius, (name, chamfer)
    assert res.level == 25.0


def test_watertight_and_outward(extracted):
    name, res, radius, dist, samples = extracted
    tm = trimesh.Trimesh(np.asarray(res.mesh.vertices), np.asarray(res.mesh.faces), process=False)
    assert tm.is_watertight and tm.is_winding_consistent
    assert tm.volume > 0
    # face normals agree with the outward direction of the analytic surface
    c = tm.triangles_center
    if name == "sphere":
        out = c
    else:
        ring = c.copy()
        ring[:, 2] = 0
        ring = 0.55 * ring / np.linalg.norm(ring, axis=1, keepdims=True)
        out = c - ring
    cos = (tm.face_normals * out).sum(1) / np.linalg.norm(out, axis=1)
    assert np.mean(cos > 0.9) > 0.99


def test_second_pass_tightens_bbox(extracted):
    name, res, radius, *_ = extracted
    lo, hi = res.bbox
    mesh_lo, mesh_hi = np.asarray(res.mesh.vertices).min(0), np.asarray(res.mesh.vertices).max(0)
    assert np.all(lo <= mesh_lo) and np.all(hi >= mesh_hi)
    assert np.all(hi - lo < 1.3 * (mesh_hi - mesh_lo) + 0.05)


def test_empty_isosurface_reports_range_and_suggests_threshold():
    f = sphere_field(radius=0.5)
    with pytest.raises(EmptyIsosurfaceError) as e:
        extract_isosurface(f, IsosurfaceOptions(resolution=24, threshold=80.0))
    msg = str(e.value)
    assert "80" in msg and "ranges from" in msg and "threshold=" in msg and "'auto'" in msg
    grid = evaluate_grid(f, 24)
    assert f"{float(grid.density.max()):.4g}" in msg
    # following the suggestion works
    sugg = float(msg.split("threshold=")[1].split(",")[0])
    res = extract_isosurface(f, IsosurfaceOptions(resolution=24, threshold=sugg))
    assert res.mesh.num_faces > 0


def test_auto_threshold_is_threestudios_mean():
    f = sphere_field(radius=0.5)
    grid = evaluate_grid(f, 32)
    d = grid.density
    assert auto_threshold(d) == pytest.approx(float(d[d > 1e-5].mean()), rel=1e-6)
    res = extract_isosurface(f, IsosurfaceOptions(resolution=32, threshold="auto"))
    assert res.level == pytest.approx(auto_threshold(d), rel=1e-6)
    with pytest.raises(EmptyIsosurfaceError):
        auto_threshold(np.zeros((4, 4, 4), np.float32))


def _two_spheres():
    def fn(params, p):
        s1 = jnp.linalg.norm(p - jnp.asarray([-0.3, 0.0, 0.0]), axis=1) - 0.45
        s2 = jnp.linalg.norm(p - jnp.asarray([0.7, 0.0, 0.0]), axis=1) - 0.08
        return sdf_to_density(jnp.minimum(s1, s2), 50.0, 0.03), jnp.zeros_like(p)

    return Field(fn, {}, jnp.asarray([[-1.0] * 3, [1.0] * 3]))


def test_small_components_are_removed():
    f = _two_spheres()
    keep = extract_isosurface(f, IsosurfaceOptions(resolution=48, min_component_faces=0))
    drop = extract_isosurface(f, IsosurfaceOptions(resolution=48, min_component_faces=0.05))
    n_keep = trimesh.Trimesh(np.asarray(keep.mesh.vertices), np.asarray(keep.mesh.faces)).split(only_watertight=False)
    n_drop = trimesh.Trimesh(np.asarray(drop.mesh.vertices), np.asarray(drop.mesh.faces)).split(only_watertight=False)
    assert len(n_keep) == 2 and len(n_drop) == 1
    assert np.asarray(drop.mesh.vertices)[:, 0].max() < 0.3  # the big one stayed


def test_remove_small_components_by_count_keeps_largest():
    a = trimesh.creation.icosphere(1)
    b = trimesh.creation.icosphere(0)
    b.vertices += 3
    m = trimesh.util.concatenate([a, b])
    v, f = remove_small_components(m.vertices, m.faces, 10_000)  # more than either: largest stays
    assert len(f) == len(a.faces) and len(v) == len(a.vertices)


def test_orientation_fixes_flipped_components():
    f = sphere_field(radius=0.5)
    grid = evaluate_grid(f, 32)
    v, faces = marching_cubes(grid, 25.0)
    v2, f2 = orient_outward(v, faces[:, ::-1], grid)
    np.testing.assert_array_equal(f2, faces)


def test_decimation_to_face_budget():
    res = extract_isosurface(sphere_field(radius=0.6), IsosurfaceOptions(resolution=64, face_budget=2000))
    tm = trimesh.Trimesh(np.asarray(res.mesh.vertices), np.asarray(res.mesh.faces), process=False)
    assert 1500 <= len(tm.faces) <= 2000
    assert tm.volume > 0 and tm.is_watertight
    assert sphere_distance(tm.vertices, 0.6).max() < 0.02


def test_bad_threshold_string():
    from sculptjax.errors import InputError

    with pytest.raises(InputError):
        extract_isosurface(sphere_field(), IsosurfaceOptions(resolution=8, threshold="mean"))
