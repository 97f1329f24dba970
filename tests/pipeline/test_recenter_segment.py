import jax.numpy as jnp
import numpy as np
import pytest

from sculptjax.core import Camera
from sculptjax.errors import InputError
from sculptjax.pipeline.recenter import apply_recenter, photo_camera, recenter_params
from sculptjax.pipeline.segment import segment_clean_background


def _disc(H, W, cx, cy, r):
    y, x = np.mgrid[0:H, 0:W] + 0.5
    return (((x - cx) ** 2 + (y - cy) ** 2) < r**2).astype(np.float32)


def test_recenter_centres_and_scales_like_the_official_code():
    m = _disc(100, 120, 30, 25, 8)  # small object off-centre
    rec = recenter_params(m, min_area=0.2)
    assert rec.scale > 1
    img = np.repeat(m[..., None], 3, -1)
    _, m2 = apply_recenter(img, m, rec)
    ys, xs = np.nonzero(m2 > 0.5)
    np.testing.assert_allclose([xs.mean() + 0.5, ys.mean() + 0.5], [60, 50], atol=1.0)
    np.testing.assert_allclose((m2 > 0.5).mean(), 0.2, atol=0.02)
    big = _disc(100, 120, 60, 50, 40)
    assert recenter_params(big).scale == 1.0


def test_photo_camera_maps_the_reference_view_back_to_the_photo():
    rec = recenter_params(_disc(64, 64, 20, 40, 5), min_area=0.2)
    ref = Camera.from_spherical(0.0, 0.0, 3.8, 20.0, width=64)
    photo = photo_camera(ref, rec)
    pts = jnp.array([[0.0, 0.1, 0.05], [0.1, -0.2, 0.0]])
    x2, _ = ref.project(pts)
    x0, _ = photo.project(pts)
    # x2 = c + s (x0 + t - c)
    c = np.array([32.0, 32.0])
    np.testing.assert_allclose(x2, c + rec.scale * (np.asarray(x0) + np.array(rec.shift) - c), atol=1e-3)


def test_empty_mask_is_an_error():
    with pytest.raises(InputError, match="empty"):
        recenter_params(np.zeros((8, 8)))


def test_segment_clean_background(rng):
    H, W = 80, 90
    img = np.ones((H, W, 3), np.float32) * [0.9, 0.9, 0.95] + rng.normal(0, 0.01, (H, W, 3))
    obj = _disc(H, W, 50, 40, 18)
    img[obj > 0] = [0.8, 0.3, 0.1]
    img[38:42, 48:52] = [0.9, 0.9, 0.95]  # a hole-like patch inside the object is filled
    m = segment_clean_background(np.clip(img, 0, 1).astype(np.float32))
    iou = (m * obj).sum() / np.maximum(m, obj).sum()
    assert iou > 0.97
    with pytest.raises(InputError, match="uniform"):
        segment_clean_background(np.ones((20, 20, 3), np.float32))
