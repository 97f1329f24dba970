"""fit_camera: a render of a known camera is recovered from its silhouette alone, the best start
wins, and bad inputs are refused.

The fits run at two sizes of one 96 px mask (``FITS``): ``96px`` (slow, `make test-slow`) fits at
the mask's size for 150 steps and recovers the angles within 0.5 degrees, the distance and image
scale within 1 % and the principal point within 0.5 px; ``64px`` (`make test`) runs the same fit at
64 px (the mask resized to it) for 100 steps and recovers the angles within 1 degree, distance and
image scale within 0.5 % and the principal point within 0.4 px: bounds a fit that does not move
from its start (5 and 8 degrees, 7 % off) fails."""

import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from sculptjax.core import Camera, Mesh
from sculptjax.errors import InputError
from sculptjax.raster import CameraParams, camera_params, fit_camera, params_camera, render, render_precompute
from sculptjax.core import Scene
from sculptjax.raster.fit_camera import _fit_starts

SIZE = 96
TRUE = CameraParams(*map(jnp.float32, (15.0, 30.0, 3.0, 30.0, SIZE / 2 + 2.0, SIZE / 2 - 1.5)))
# A start off in every number: 5 deg, -8 deg, +7 % distance, +2 deg field of view, 2 px.
INIT = CameraParams(*map(jnp.float32, (20.0, 22.0, 3.2, 32.0, SIZE / 2, SIZE / 2)))
OFFSETS = ((0.0, 0.0), (0.0, -15.0), (0.0, 15.0))
KNOWN_FOVY = ("elevation", "azimuth", "distance", "principal")
# Per fit: its size and steps, and the bounds on angles (deg), distance and image scale (ratio)
# and principal point (mask px). 64 px is about half a 96 px fit's cost at 100 steps; fitted at
# 64 px, a 64 px mask leaves elevation 2 degrees off (too coarse a silhouette), the 96 px mask
# resized to 64 px pins it to about 0.6 degrees.
FITS = {
    "96px": dict(size=96, steps=150, angle=0.5, scale=0.01, px=0.5),
    "64px": dict(size=64, steps=100, angle=1.0, scale=0.005, px=0.4),
}


def asymmetric_mesh() -> Mesh:
    """An ellipsoid with a box and a ball attached off-centre: no view repeats its silhouette."""
    a = trimesh.creation.icosphere(subdivisions=2)
    a.vertices *= [0.5, 0.3, 0.4]
    b = trimesh.creation.box((0.3, 0.2, 0.5))
    b.apply_translation([0.2, 0.25, 0.3])
    c = trimesh.creation.icosphere(subdivisions=1, radius=0.18)
    c.apply_translation([-0.3, -0.2, -0.25])
    m = trimesh.util.concatenate([a, b, c])
    return Mesh.create(m.vertices, m.faces)


@pytest.fixture(scope="module", params=[pytest.param("96px", marks=pytest.mark.slow), "64px"])
def problem(request):
    """The mask of a render of TRUE; a fit with the field of view known (the pipeline's case:
    the reference camera's), and one with it free too, run with the first fit's plan (one
    compiled fit for both: ``free`` is an argument of the program, not part of it); the fits'
    entry of FITS."""
    case = FITS[request.param]
    steps, size = case["steps"], case["size"]
    mesh = asymmetric_mesh()
    cam = params_camera(TRUE, width=SIZE, height=SIZE)
    scene = Scene.create([mesh], cam)
    mask = np.asarray(render(scene, precomputed=render_precompute(scene), outputs=("mask",)).mask)
    known = fit_camera(mesh, mask, INIT._replace(fovy=TRUE.fovy), steps=steps, offsets=OFFSETS, size=size,
                       fit=KNOWN_FOVY)
    compiled = _fit_starts._cache_size()
    free = fit_camera(mesh, mask, INIT, steps=steps, offsets=OFFSETS, size=size, plan=known.plan)
    return mesh, mask, known, free, _fit_starts._cache_size() - compiled, case


def test_recovers_the_camera_of_a_render(problem):
    _, mask, fit, _, _, case = problem
    p, angle, px = fit.params, case["angle"], case["px"]
    assert 0.05 < mask.mean() < 0.5  # the object is in view and not filling it
    assert abs(float(p.elevation - TRUE.elevation)) < angle
    assert abs(float(p.azimuth - TRUE.azimuth)) < angle
    assert abs(float(p.distance / TRUE.distance) - 1.0) < case["scale"]
    assert abs(float(p.cx - TRUE.cx)) < px and abs(float(p.cy - TRUE.cy)) < px
    assert float(p.fovy) == pytest.approx(float(TRUE.fovy), abs=1e-4)  # not fitted: kept
    # the start was off by more than the tolerances
    assert abs(float(INIT.azimuth - TRUE.azimuth)) > 5 and abs(float(INIT.distance / TRUE.distance) - 1) > 0.05


def test_free_field_of_view_recovers_angles_and_image_scale(problem):
    """Distance and field of view trade against each other (only perspective tells them apart);
    the angles, the principal point and the image scale f / d are what a silhouette pins down."""
    _, _, _, fit, _, case = problem
    p, angle, px = fit.params, case["angle"], case["px"]
    assert abs(float(p.elevation - TRUE.elevation)) < angle
    assert abs(float(p.azimuth - TRUE.azimuth)) < angle
    focal = lambda q: 1.0 / (float(q.distance) * np.tan(np.deg2rad(float(q.fovy)) / 2))
    assert abs(focal(p) / focal(TRUE) - 1.0) < case["scale"]
    assert abs(focal(INIT) / focal(TRUE) - 1.0) > 0.1
    assert abs(float(p.cx - TRUE.cx)) < px and abs(float(p.cy - TRUE.cy)) < px


def test_best_start_and_returned_camera_agree(problem):
    _, _, fit, free, recompiled, case = problem
    losses = np.asarray(fit.start_losses)
    assert fit.best == int(np.argmin(losses)) and float(fit.loss) == losses.min()
    assert fit.history.shape == (len(OFFSETS), case["steps"])
    assert float(fit.history[fit.best, -1]) < 0.1 * float(fit.history[fit.best, 0])
    np.testing.assert_allclose(np.asarray(fit.starts)[:, 1] - float(INIT.azimuth), [0.0, -15.0, 15.0], atol=1e-5)
    again = params_camera(fit.params, width=SIZE, height=SIZE)
    np.testing.assert_allclose(np.asarray(fit.camera.world_to_camera), np.asarray(again.world_to_camera), atol=1e-6)
    assert (fit.camera.width, fit.camera.height) == (SIZE, SIZE)
    assert free.plan == fit.plan and recompiled == 0  # a fit given a plan reuses its program


def test_camera_params_round_trip():
    cam = Camera.from_spherical(-12.0, 135.0, 2.5, 40.0, width=48, height=32)
    p = camera_params(cam)
    np.testing.assert_allclose([float(v) for v in p], [-12.0, 135.0, 2.5, 40.0, 24.0, 16.0], rtol=1e-5, atol=1e-4)
    back = params_camera(p, width=48, height=32)
    np.testing.assert_allclose(np.asarray(back.world_to_camera), np.asarray(cam.world_to_camera), atol=1e-5)
    np.testing.assert_allclose(float(back.fy), float(cam.fy), rtol=1e-5)


@pytest.mark.parametrize("kwargs, match", [
    (dict(fit=("elevation", "roll")), "fit must be"),
    (dict(fit="azimuth"), "fit must be"),
    (dict(offsets=()), "offsets"),
    (dict(steps=0), "steps"),
    (dict(lr=float("nan")), "lr"),
    (dict(plan=(8, 8)), "plan must be a RasterPlan"),
])
def test_bad_options_are_refused(kwargs, match):
    mesh = asymmetric_mesh()
    mask = np.zeros((SIZE, SIZE), np.float32)
    mask[20:40, 20:40] = 1.0
    with pytest.raises(InputError, match=match):
        fit_camera(mesh, mask, INIT, **kwargs)


def test_bad_masks_and_inits_are_refused():
    mesh = asymmetric_mesh()
    with pytest.raises(InputError, match="empty"):
        fit_camera(mesh, np.zeros((SIZE, SIZE), np.float32), INIT)
    with pytest.raises(InputError, match=r"\[0, 1\]"):
        fit_camera(mesh, np.full((SIZE, SIZE), 2.0, np.float32), INIT)
    good = np.zeros((SIZE, SIZE), np.float32)
    good[20:40, 20:40] = 1.0
    with pytest.raises(InputError, match="32x32"):
        fit_camera(mesh, good, Camera.from_spherical(0.0, 0.0, 3.0, 30.0, width=32))
    with pytest.raises(InputError, match="distance > 0"):
        fit_camera(mesh, good, INIT._replace(distance=jnp.float32(-1.0)))
