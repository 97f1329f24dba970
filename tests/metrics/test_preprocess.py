"""Our preprocessing equals transformers' image processors (PIL backend) before normalisation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image
from scipy.ndimage import gaussian_filter
from transformers import CLIPImageProcessor, DPTImageProcessor, ViTImageProcessor
from transformers.image_utils import PILImageResampling

from sculptjax.errors import InputError
from sculptjax.metrics import CLIP_SPEC, DINO_SPEC, VIT_PROCESSOR_SPEC, dpt_spec, preprocess, resize_crop, to_rgb
from sculptjax.metrics.preprocess import IMAGENET_MEAN, IMAGENET_STD

SIZES = [(37, 53), (301, 199), (224, 224), (500, 333), (97, 1000), (255, 257)]


def _processors():
    dreambooth = ViTImageProcessor(size={"shortest_edge": 256}, do_center_crop=True,
                                   crop_size={"height": 224, "width": 224}, resample=PILImageResampling.BICUBIC,
                                   image_mean=list(IMAGENET_MEAN), image_std=list(IMAGENET_STD))
    return {"vit-default": (ViTImageProcessor(), VIT_PROCESSOR_SPEC), "dino-dreambooth": (dreambooth, DINO_SPEC),
            "clip": (CLIPImageProcessor(), CLIP_SPEC), "dpt": (DPTImageProcessor(), dpt_spec(384))}


def _theirs(proc, img, **kw):
    return proc(img, return_tensors="np", do_normalize=False, **kw)["pixel_values"][0].transpose(1, 2, 0)


def _image(rng, h, w, kind):
    if kind == "noise":
        return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    s = rng.uniform(0.7, 4.0)
    x = gaussian_filter(rng.uniform(0, 255, (h, w, 3)), (s, s, 0))
    return np.round((x - x.min()) / (np.ptp(x) + 1e-9) * 255).astype(np.uint8)


@pytest.mark.parametrize("name", ["vit-default", "dino-dreambooth", "clip", "dpt"])
def test_matches_reference_processor(rng, name):
    proc, spec = _processors()[name]
    errs = []
    for kind in ("smooth", "noise"):
        for h, w in SIZES:
            img = _image(rng, h, w, kind)
            ref = _theirs(proc, img)
            ours = np.asarray(resize_crop(jnp.asarray(img, jnp.float32) / 255.0, spec))
            assert ours.shape == ref.shape
            errs.append(np.abs(ours - ref).ravel() * 255)
    e = np.concatenate(errs)
    # both round to uint8 levels; where PIL's fixed-point sum and our float sum straddle a rounding
    # boundary the two differ by one level
    assert e.max() <= 1.0 + 1e-4, e.max()
    assert (e > 0.5).mean() < 0.25, (e > 0.5).mean()  # most values are the same level (PIL rounds between passes too)


def test_rgba_gray_and_backgrounds(rng):
    rgba = rng.integers(0, 256, (41, 67, 4), dtype=np.uint8)
    ref = _theirs(CLIPImageProcessor(), rgba)  # transformers composites onto white
    from transformers.image_transforms import convert_to_rgb

    white = convert_to_rgb(rgba, return_numpy=True) / 255.0  # rounds the composite to uint8
    assert np.abs(to_rgb(rgba, "white") - white).max() <= 0.5 / 255 + 1e-6
    ours = np.asarray(resize_crop(jnp.asarray(to_rgb(rgba, "white")), CLIP_SPEC))
    assert np.abs(ours - ref).max() <= 2.0 / 255 + 1e-6  # one level of resampling + the composite's rounding
    a = rgba[..., 3:] / 255.0
    np.testing.assert_allclose(to_rgb(rgba, "black"), rgba[..., :3] / 255.0 * a, atol=1e-6)
    gray = rng.integers(0, 256, (30, 20), dtype=np.uint8)
    g = to_rgb(gray)
    assert g.shape == (30, 20, 3) and np.all(g[..., 0] == g[..., 2])
    la = np.stack([gray, np.zeros_like(gray)], -1)  # fully transparent gray+alpha -> background
    assert np.all(to_rgb(la, "white") == 1.0) and np.all(to_rgb(la, "black") == 0.0)


def test_paths_and_bad_input(tmp_path, rng):
    img = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    Image.fromarray(img).save(tmp_path / "a.png")
    np.testing.assert_array_equal(np.asarray(preprocess(tmp_path / "a.png", CLIP_SPEC)),
                                  np.asarray(preprocess(img, CLIP_SPEC)))
    (tmp_path / "bad.png").write_bytes(b"not an image")
    with pytest.raises(InputError, match="cannot read image"):
        to_rgb(tmp_path / "bad.png")
    with pytest.raises(InputError, match="does not exist"):
        to_rgb(tmp_path / "missing.png")
    with pytest.raises(InputError, match="zero size"):
        to_rgb(np.zeros((0, 5, 3), np.uint8))
    with pytest.raises(InputError, match=r"\[0, 1\]"):
        to_rgb(np.full((4, 4, 3), 2.0, np.float32))
    with pytest.raises(InputError, match="HxWxC"):
        to_rgb(np.zeros((4, 4, 5), np.uint8))


def test_preprocessing_is_differentiable(rng):
    x = jnp.asarray(rng.uniform(0.2, 0.8, (23, 31, 3)).astype(np.float32))
    g = jax.grad(lambda im: jnp.sum(resize_crop(im, DINO_SPEC) ** 2))(x)
    assert np.all(np.isfinite(np.asarray(g))) and float(jnp.abs(g).sum()) > 0
