"""Triangle ids and depth against an independent renderer: embree ray casting through trimesh.

Criterion: ids and depth agree on >= 99.9 % of the pixels whose centre is not within one
pixel of an edge of the triangle either renderer sees there; relative depth error <= 1e-4; on a
sphere, the demo asset and a mesh of >= 100k triangles, at several cameras including ones where
geometry crosses the near plane (and one where the camera sits inside the mesh).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from sculptjax.core import Camera
from sculptjax.raster import raster_plan, rasterize, interpolate

from tests.raster.reference import compare

pytestmark = pytest.mark.heavy  # collected first (tests/conftest.py)


def _bumpy_sphere(count=160):
    m = trimesh.creation.uv_sphere(radius=1.0, count=[count, count])
    v = m.vertices
    r = 1.0 + 0.04 * np.sin(7 * v[:, 0]) * np.cos(5 * v[:, 1]) * np.sin(3 * v[:, 2] + 1)
    return v * r[:, None], m.faces


def _sphere():
    m = trimesh.creation.icosphere(subdivisions=4)
    return m.vertices, m.faces


def _demo():
    from sculptjax.demo import build_demo_asset

    mesh = build_demo_asset(texture_size=16, background_size=16).mesh
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


@jax.jit
def _clip_positions(cams, vertices):
    """(B, V, 4) clip positions of the vertices in a batch of cameras (one program per mesh)."""
    return jax.vmap(lambda c: c.to_clip(vertices))(cams)


@jax.jit
def _view_depth(cams, vertices, faces, frags):
    """(B, H, W) camera-space depth of the visible surface, 0 on background, per view."""
    def one(cam, fr):
        zview = -cam.to_view(vertices)[:, 2:3]
        return jnp.where(fr.tri_id >= 0, interpolate(zview, fr, faces)[..., 0], 0.0)

    return jax.vmap(one)(cams, frags)


def _depth(vertices, faces, frags, cam):
    """_view_depth of one unbatched view (the near-plane test's single quad)."""
    batch = jax.tree_util.tree_map(lambda a: a[None], (cam, frags))
    return np.asarray(_view_depth(batch[0], jnp.asarray(vertices, jnp.float32),
                                  jnp.asarray(faces, jnp.int32), batch[1])[0])


def _rasterize_case(name, derivatives=False):
    """Cameras, clip positions and fragments of a case, all views in one batched call with the
    plan measured over them."""
    build, res, cams = CASES[name]
    vertices, faces = build()
    cameras = [Camera.from_spherical(e, a, d, f, width=res, near=n) for e, a, d, f, n in cams]
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *cameras)
    v32, f32 = jnp.asarray(vertices, jnp.float32), jnp.asarray(faces, jnp.int32)
    pos = _clip_positions(stacked, v32)
    frags = rasterize(pos, f32, res, plan=raster_plan(pos, f32, res), derivatives=derivatives)
    depth = np.asarray(_view_depth(stacked, v32, f32, frags))
    return dict(vertices=vertices, faces=faces, cameras=cameras, pos=pos, frags=frags, depth=depth)


CASES = {
    # name: (mesh builder, resolution, [(elevation, azimuth, distance, fovy, near)])
    "sphere": (_sphere, 192, [(10, 30, 3.8, 20, 0.1), (60, -120, 2.5, 50, 0.1),
                              (5, 200, 1.05, 60, 0.1),   # near plane cuts the sphere open
                              (0, 0, 0.5, 90, 0.1)]),     # camera inside the sphere
    "demo": (_demo, 320, [(0, 0, 3.8, 20, 0.1), (30, 135, 3.0, 25, 0.1),
                          (0, 0, 0.6, 60, 0.15)]),          # near plane through the body
    "big": (_bumpy_sphere, 512, [(20, 40, 1.6, 45, 0.1), (-30, 250, 1.15, 70, 0.1)]),
}


@pytest.fixture(scope="module")
def sphere_case():
    """The sphere case rasterized once with derivatives: the embree comparison and the float64
    barycentrics test read the same fragments (one compiled rasterizer for both)."""
    return _rasterize_case("sphere", derivatives=True)


# the >= 100k-triangle mesh at 512 px runs in `make test-slow`; the sphere and the demo asset, the
# same rasterizer at smaller sizes, are its fast twins in `make test`
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n == "big" else n for n in CASES])
def test_ids_and_depth_match_embree(name, request):
    _, res, cams = CASES[name]
    case = request.getfixturevalue("sphere_case") if name == "sphere" else _rasterize_case(name)
    vertices, faces, frags = case["vertices"], case["faces"], case["frags"]
    if name == "big":
        assert len(faces) >= 100_000
    assert not np.any(np.isnan(np.asarray(frags.bary)))
    tri_id = np.asarray(frags.tri_id)
    for k, cam in enumerate(case["cameras"]):
        stats = compare(vertices, faces, cam, tri_id[k], case["depth"][k])
        assert stats["kept"] > 0.15 * res * res, stats  # the test is not vacuous
        assert stats["kept_hits"] > max(1000, 0.01 * res * res), stats
        assert stats["id_agreement"] >= 0.999, (name, cams[k], stats)
        assert stats["max_rel_depth"] <= 1e-4, (name, cams[k], stats)


def test_near_plane_crossing_has_no_mirrored_geometry():
    """A quad that passes through the eye plane: only the part in front of the near plane shows."""
    # Ground quad z = -0.2 from x = -5 to 5; the camera stands at the origin looking along +x.
    verts = np.array([[-5, -5, -0.2], [5, -5, -0.2], [5, 5, -0.2], [-5, 5, -0.2]], np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    from sculptjax.core import look_at

    cam = Camera.create(look_at((0.0, 0.0, 0.0), (1.0, 0.0, 0.0)), width=64, height=64, fovy=90, near=0.05)
    frags = rasterize(cam.to_clip(jnp.asarray(verts)), faces, 64)
    tid = np.asarray(frags.tri_id)
    assert np.all(tid[:31] == -1)  # nothing above the horizon (a mirrored copy would land there)
    assert np.all(tid[40:] >= 0)   # the floor below is there
    assert np.all(np.isfinite(np.asarray(frags.bary)))
    stats = compare(verts, faces, cam, tid, _depth(verts, faces, frags, cam))
    assert stats["id_agreement"] >= 0.999 and stats["max_rel_depth"] <= 1e-4, stats


def _float64_barycentrics(pos, faces, tri_id, res, offset=(0.0, 0.0)):
    """Perspective-correct barycentrics at the pixel centres (shifted by ``offset`` pixels) in
    float64: the solution l of M l = (X, Y, 1) with M the (x, y, w) clip columns, normalised."""
    hit = tri_id.reshape(-1) >= 0
    i, j = np.divmod(np.arange(res * res), res)
    X = (2 * (j + offset[0]) + 1) / res - 1
    Y = 1 - (2 * (i + offset[1]) + 1) / res
    c = np.asarray(pos, np.float64)[np.asarray(faces)[tri_id.reshape(-1)[hit]]]  # (n, 3, 4)
    M = np.stack([c[..., 0], c[..., 1], c[..., 3]], 1)
    lam = np.linalg.solve(M, np.stack([X[hit], Y[hit], np.ones(hit.sum())], 1)[..., None])[..., 0]
    return hit, lam / lam.sum(1, keepdims=True)


def test_barycentrics_and_derivatives_match_float64(sphere_case):
    """bary and bary_db against the float64 solution of the same clip-space triangles, at cameras
    in front of the sphere, with the near plane cutting it, and inside it (homogeneous triangles);
    all four views in one batched call."""
    _, res, cams = CASES["sphere"]
    faces, frags = sphere_case["faces"], sphere_case["frags"]
    pos, tri_ids = np.asarray(sphere_case["pos"]), np.asarray(frags.tri_id)
    bary, bary_db = np.asarray(frags.bary), np.asarray(frags.bary_db)
    h = 1e-3
    for k in range(len(cams)):
        tri = tri_ids[k]
        hit, ref = _float64_barycentrics(pos[k], faces, tri, res)
        assert hit.sum() > 0.2 * res * res
        ours = bary[k].reshape(-1, 3)
        assert np.all(ours[~hit] == 0)
        # Triangles seen edge-on at the silhouette are ill-conditioned for float32 inputs (up to
        # ~8e-4 there, as for the corner-based formula this replaced): the bound is on 99.9 %.
        err = np.abs(ours[hit] - ref).max(1)
        assert np.quantile(err, 0.999) <= 5e-5 and err.max() <= 2e-3, (cams[k], np.quantile(err, 0.999), err.max())
        # derivatives per pixel step: central differences of the float64 solution
        db = bary_db[k].reshape(-1, 3, 2)[hit]
        for axis, (dx, dy) in enumerate([(h, 0.0), (0.0, h)]):
            fd = (_float64_barycentrics(pos[k], faces, tri, res, (dx, dy))[1]
                  - _float64_barycentrics(pos[k], faces, tri, res, (-dx, -dy))[1]) / (2 * h)
            derr = np.abs(db[..., axis] - fd).max(1) / max(1e-3, np.abs(fd).max())
            assert np.quantile(derr, 0.999) <= 1e-3, (cams[k], axis, np.quantile(derr, 0.999))
