"""recenter.method=fit: the pipeline's camera stage moves the reference camera to the one that
took the photo (its mesh's silhouette against the photo's mask), and the render uses it."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from sculptjax.core import Camera, Scene, SceneObject
from sculptjax.errors import ConfigError, InputError
from sculptjax.io import load_mesh, save_image
from sculptjax.pipeline.recenter import camera_from_dict, camera_to_dict
from sculptjax.pipeline.sculpt import load_pipeline_config, sculpt
from sculptjax.raster import CameraParams, params_camera, render
from sculptjax.sweep.cases import load_case_manifest

SIZE = 64
# The photo's camera: the reference view (0, 0, 3.8, 20) turned, moved back and off-centre.
PHOTO = CameraParams(*map(jnp.float32, (4.0, 7.0, 3.95, 20.0, SIZE / 2 + 2.0, SIZE / 2 - 1.0)))


@pytest.fixture(scope="module")
def photo_case(builtin_cases, tmp_path_factory):
    case = {c.category: c for c in load_case_manifest(builtin_cases)}["rotation"]
    d = tmp_path_factory.mktemp("photo")
    mesh = load_mesh(case.mesh)
    res = render(Scene.create([mesh], params_camera(PHOTO, width=SIZE, height=SIZE)))
    save_image(d / "photo.png", np.asarray(res.rgb))
    save_image(d / "mask.png", np.asarray(res.mask))
    save_image(d / "background.png", np.zeros((SIZE, SIZE, 3), np.float32))
    return case, d


@pytest.fixture(scope="module")
def fitted_run(photo_case, tmp_path_factory):
    case, d = photo_case
    run = tmp_path_factory.mktemp("run")
    # one start (the bbox camera): the best of the default five here, and multi-start selection
    # is fit_camera's own (tests/raster/test_fit_camera.py)
    cfg = load_pipeline_config(None, ["recenter.method=fit", f"recenter.fit_size={SIZE}", "recenter.fit_steps=80",
                                      "recenter.fit_starts=1", "stop_after=render"])
    res = sculpt(str(d / "photo.png"), class_name=case.class_name, edit=case.edit, cfg=cfg, run_dir=run,
                 mask=str(d / "mask.png"), mesh=case.mesh, background=str(d / "background.png"),
                 category=case.category)
    return res, run


def test_camera_stage_recovers_the_photo_camera(fitted_run):
    res, run = fitted_run
    assert res.stages["camera"].ran
    rec = json.loads((run / "camera" / "camera.json").read_text())
    p = rec["params"]
    # at 64 px and 80 steps, coarser than tests/raster/test_fit_camera.py: a small tilt of this
    # near-symmetric creature and a vertical shift of the principal point look alike
    assert abs(p["azimuth"] - float(PHOTO.azimuth)) < 1.0 and abs(p["elevation"] - float(PHOTO.elevation)) < 2.0
    assert abs(p["distance"] / float(PHOTO.distance) - 1) < 0.02
    assert abs(p["cx"] - float(PHOTO.cx)) < 1.0 and abs(p["cy"] - float(PHOTO.cy)) < 1.0
    assert p["fovy"] == pytest.approx(20.0, abs=1e-3)  # fit_fovy=false keeps the reference's
    assert rec["iou_init"] < 0.9 < rec["iou_fit"]


def test_render_stage_uses_the_fitted_camera(fitted_run):
    res, run = fitted_run
    from sculptjax.io import load_mask

    cam = camera_from_dict(json.loads((run / "camera" / "camera.json").read_text())["camera"])
    edited = load_mesh(run / "edit" / "edited.glb")
    # the render stage's scene and shading: its compiled program, run at the recorded camera
    scene = Scene.create([SceneObject(edited, jnp.eye(4, dtype=jnp.float32), "edited")], cam)
    expect = np.asarray(render(scene, shading=load_pipeline_config(None, []).render.shading).mask)
    np.testing.assert_array_equal(load_mask(res.files["render_mask"]) > 0.5, expect > 0.5)
    assert res.stages["render"].ran


def test_bbox_runs_have_no_camera_stage_and_bad_methods_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="recenter.method"):
        load_pipeline_config(None, ["recenter.method=snap"])
    assert load_pipeline_config(None, []).recenter.method == "bbox"
    for n in (0, 6):
        with pytest.raises(ConfigError, match="recenter.fit_starts"):
            load_pipeline_config(None, [f"recenter.fit_starts={n}"])


def test_camera_records_round_trip():
    cam = Camera.from_spherical(10.0, -30.0, 2.0, 35.0, width=40, height=30)
    back = camera_from_dict(json.loads(json.dumps(camera_to_dict(cam))))
    for k in ("world_to_camera", "fx", "fy", "cx", "cy", "near", "far"):
        np.testing.assert_allclose(np.asarray(getattr(back, k)), np.asarray(getattr(cam, k)), rtol=1e-6, atol=1e-7)
    assert (back.width, back.height) == (40, 30)
    with pytest.raises(InputError, match="camera record"):
        camera_from_dict({"fx": 1.0})
