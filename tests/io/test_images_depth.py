import os

import numpy as np
import pytest
from PIL import Image

from sculptjax.errors import InputError
from sculptjax.io import load_depth_exr, load_image, load_mask, save_depth_exr, save_image


def test_png_rgba_splits_into_rgb_and_mask(tmp_path, rng):
    a = rng.integers(0, 256, (9, 7, 4), dtype=np.uint8)
    Image.fromarray(a, "RGBA").save(tmp_path / "x.png")
    rgb, mask = load_image(tmp_path / "x.png")
    assert rgb.shape == (9, 7, 3) and rgb.dtype == np.float32 and mask.shape == (9, 7)
    np.testing.assert_array_equal(np.round(rgb * 255), a[..., :3])
    np.testing.assert_array_equal(np.round(mask * 255), a[..., 3])


@pytest.mark.parametrize("mode", ["L", "P", "LA", "I;16"])
def test_other_modes(tmp_path, rng, mode):
    if mode == "I;16":
        arr = rng.integers(0, 65536, (5, 6), dtype=np.uint16)
        Image.fromarray(arr).save(tmp_path / "x.png")
        rgb, mask = load_image(tmp_path / "x.png")
        np.testing.assert_allclose(rgb[..., 0], arr / 65535.0, atol=1e-6)
        return
    base = Image.fromarray(rng.integers(0, 256, (5, 6, 3), dtype=np.uint8), "RGB")
    im = base.convert(mode) if mode != "P" else base.quantize(8)
    im.save(tmp_path / "x.png")
    rgb, mask = load_image(tmp_path / "x.png")
    assert rgb.shape == (5, 6, 3)
    assert (mask is not None) == (mode == "LA")
    if mode == "P":
        np.testing.assert_array_equal(np.round(rgb * 255), np.asarray(im.convert("RGB")))


def test_jpeg_and_save_round_trip(tmp_path, rng):
    img = rng.uniform(0, 1, (8, 8, 3)).astype(np.float32)
    save_image(tmp_path / "a.png", img)
    back, _ = load_image(tmp_path / "a.png")
    np.testing.assert_allclose(back, np.round(img * 255) / 255, atol=1e-6)
    save_image(tmp_path / "a.jpg", img)
    assert load_image(tmp_path / "a.jpg")[0].shape == (8, 8, 3)
    save_image(tmp_path / "m.png", img, mask=np.ones((8, 8)))
    assert load_image(tmp_path / "m.png")[1] is not None
    assert load_mask(tmp_path / "m.png").shape == (8, 8)


def test_exr_image_round_trip(tmp_path, rng):
    img = rng.normal(size=(6, 5, 3)).astype(np.float32)
    save_image(tmp_path / "a.exr", img)
    back, mask = load_image(tmp_path / "a.exr")
    np.testing.assert_array_equal(back, img)
    assert mask is None


def test_depth_exr_bit_exact_with_inf_nan(tmp_path, rng):
    d = rng.uniform(0, 10, (13, 17)).astype(np.float32)
    d[0, 0], d[1, 1], d[2, 2], d[3, 3] = np.inf, np.nan, -np.inf, 0.0
    save_depth_exr(tmp_path / "d.exr", d)
    back = load_depth_exr(tmp_path / "d.exr")
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back.view(np.uint32), d.view(np.uint32))


def test_missing_and_unreadable(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        load_image(tmp_path / "nope.png")
    (tmp_path / "bad.png").write_bytes(b"this is not an image")
    with pytest.raises(InputError, match="not a readable image"):
        load_image(tmp_path / "bad.png")
    with pytest.raises(InputError, match="does not exist"):
        load_depth_exr(tmp_path / "nope.exr")


def test_writers_are_atomic(tmp_path, monkeypatch):
    # A failure while writing leaves neither a final file nor a temporary one behind.
    target = tmp_path / "out.png"
    def boom(self, *a, **k):
        raise RuntimeError("disk full")
    monkeypatch.setattr(Image.Image, "save", boom)
    with pytest.raises(RuntimeError):
        save_image(target, np.zeros((4, 4, 3)))
    assert os.listdir(tmp_path) == []


def test_bad_shapes_to_save(tmp_path):
    with pytest.raises(InputError):
        save_image(tmp_path / "x.png", np.zeros((4, 4, 2)))
    with pytest.raises(InputError, match="extension"):
        save_image(tmp_path / "x.bmpx", np.zeros((4, 4, 3)))
    with pytest.raises(InputError):
        save_depth_exr(tmp_path / "d.exr", np.zeros((2, 2, 2)))
