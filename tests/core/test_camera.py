import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sculptjax.core import Camera, look_at, sample_spherical_cameras, spherical_position
from sculptjax.errors import InputError


def test_reference_view_position():
    # The official code's reference view: elevation 0, azimuth 0, distance 3.8, fovy 20.
    cam = Camera.from_spherical(0.0, 0.0, 3.8, 20.0, width=256)
    np.testing.assert_allclose(cam.position, [3.8, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(cam.fovy, 20.0, rtol=1e-6)
    # The origin projects to the image centre at depth 3.8.
    px, d = cam.project(jnp.zeros((1, 3)))
    np.testing.assert_allclose(px, [[128.0, 128.0]], atol=1e-4)
    np.testing.assert_allclose(d, [3.8], rtol=1e-6)


@pytest.mark.parametrize("e,a,expected", [(0, 90, (0, 1, 0)), (90, 0, (0, 0, 1)), (30, 180, (-np.cos(np.pi / 6), 0, 0.5))])
def test_spherical_convention(e, a, expected):
    np.testing.assert_allclose(spherical_position(e, a, 1.0), expected, atol=1e-6)


def test_known_points_project_to_known_pixels():
    cam = Camera.from_spherical(0.0, 0.0, 4.0, 90.0, width=200, height=100)
    # fovy 90 -> fy = 50 px; +z world is image up, +y world is image right (camera at +x, facing -x).
    pts = jnp.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
    px, depth = cam.project(pts)
    np.testing.assert_allclose(px[0], [100.0, 50.0 - 50.0 / 4.0], atol=1e-4)
    np.testing.assert_allclose(px[1], [100.0 - 50.0 / 4.0, 50.0], atol=1e-4)
    np.testing.assert_allclose(depth, [4.0, 4.0, 3.0], atol=1e-5)


def test_projection_matrix_agrees_with_project(rng):
    cam = Camera.from_spherical(25.0, -70.0, 3.0, 40.0, width=64, height=48)
    pts = jnp.asarray(rng.uniform(-0.5, 0.5, (20, 3)), jnp.float32)
    clip = cam.to_clip(pts)
    ndc = clip[:, :3] / clip[:, 3:]
    px, depth = cam.project(pts)
    np.testing.assert_allclose((ndc[:, 0] + 1) / 2 * 64, px[:, 0], atol=1e-3)
    np.testing.assert_allclose((1 - ndc[:, 1]) / 2 * 48, px[:, 1], atol=1e-3)
    np.testing.assert_allclose(clip[:, 3], depth, rtol=1e-5)
    assert np.all(np.abs(ndc[:, 2]) < 1)


def test_unproject_round_trip(rng):
    cam = Camera.from_spherical(-10.0, 33.0, 2.5, 30.0, width=80)
    pts = jnp.asarray(rng.uniform(-0.5, 0.5, (50, 3)), jnp.float32)
    px, d = cam.project(pts)
    np.testing.assert_allclose(cam.unproject(px, d), pts, atol=1e-6)


@pytest.mark.parametrize("convention", ["opencv", "colmap"])
def test_opencv_round_trip(convention):
    cam = Camera.from_spherical(20.0, 130.0, 3.0, 35.0, width=120, height=90)
    K, R, t = cam.to_opencv(convention)
    back = Camera.from_opencv(K, R, t, width=120, height=90, convention=convention)
    np.testing.assert_allclose(back.world_to_camera, cam.world_to_camera, atol=1e-6)
    for a in ("fx", "fy", "cx", "cy"):
        np.testing.assert_allclose(getattr(back, a), getattr(cam, a), atol=1e-6)
    # OpenCV's projection of a point agrees with ours (its pixel centres sit at integers).
    p = jnp.array([0.1, -0.2, 0.3])
    xc = R @ p + t
    uv = (K @ xc)[:2] / xc[2]
    ours, _ = cam.project(p[None])
    off = 0.5 if convention == "opencv" else 0.0
    np.testing.assert_allclose(uv + off, ours[0], atol=1e-4)


def test_look_at_straight_down_is_finite():
    m = look_at([0.0, 0.0, 3.0])
    assert np.all(np.isfinite(np.asarray(m)))
    np.testing.assert_allclose(np.asarray(m[:3, :3]) @ np.asarray(m[:3, :3]).T, np.eye(3), atol=1e-6)


def test_random_sampling_is_seeded_and_in_range(key):
    cams, (e, a, d) = sample_spherical_cameras(key, 16, width=32)
    cams2, (e2, _, _) = sample_spherical_cameras(key, 16, width=32)
    np.testing.assert_array_equal(e, e2)
    assert cams.world_to_camera.shape == (16, 4, 4)
    assert np.all((e >= -10) & (e <= 80)) and np.all((a >= -180) & (a <= 180))
    pos = jax.vmap(lambda c: c.position)(cams)
    np.testing.assert_allclose(jnp.linalg.norm(pos, axis=-1), 3.8, rtol=1e-5)


def test_camera_is_a_pytree_and_jit_friendly():
    cam = Camera.from_spherical(0.0, 0.0, 3.8, 20.0, width=32)
    f = jax.jit(lambda c, p: c.project(p)[0])
    out = f(cam, jnp.zeros((1, 3)))
    np.testing.assert_allclose(out, [[16.0, 16.0]], atol=1e-4)


@pytest.mark.parametrize("kw", [dict(width=0), dict(fovy=0.0), dict(fovy=200.0), dict(distance=-1.0)])
def test_bad_camera_arguments(kw):
    args = dict(elevation=0.0, azimuth=0.0, distance=3.0, fovy=30.0, width=32)
    args.update(kw)
    with pytest.raises(InputError):
        Camera.from_spherical(args["elevation"], args["azimuth"], args["distance"], args["fovy"], width=args["width"])
