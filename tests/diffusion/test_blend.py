"""Blend-in pieces: dilation and resize against OpenCV-/torch-equivalent references, inpainting."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch
from scipy.ndimage import maximum_filter

from sculptjax.diffusion.blend import blend_in, dilate_mask, latent_mask, noise_to_level, resize_mask_nearest
from sculptjax.diffusion.inpaint import inpaint_background
from sculptjax.errors import InputError


@pytest.mark.parametrize("k", [1, 3, 41, 8])
def test_dilation_matches_square_max_filter(rng, k):
    m = (rng.random((67, 53)) > 0.985).astype(np.float32)
    ours = np.asarray(dilate_mask(jnp.asarray(m), k))
    # cv2.dilate with np.ones((k, k)): anchor k//2 from the top-left, constant border.
    origin = 0 if k % 2 else -1
    ref = maximum_filter(m, size=(k, k), mode="constant", cval=0.0, origin=(origin, origin)) if k > 1 else m
    np.testing.assert_array_equal(ours, ref)
    assert ours.sum() >= m.sum()


@pytest.mark.parametrize("src,dst", [((64, 64), (8, 8)), ((100, 60), (13, 7)), ((32, 48), (64, 96))])
def test_resize_nearest_matches_torch(rng, src, dst):
    m = rng.random(src).astype(np.float32)
    ref = torch.nn.functional.interpolate(torch.from_numpy(m)[None, None], dst, mode="nearest")[0, 0].numpy()
    np.testing.assert_array_equal(np.asarray(resize_mask_nearest(jnp.asarray(m), dst)), ref)


def test_latent_mask_binary_and_covers_object():
    m = np.zeros((64, 64), np.float32)
    m[30:34, 30:34] = 1.0
    lm = np.asarray(latent_mask(jnp.asarray(m), (8, 8), kernel_size=9))
    assert set(np.unique(lm)) <= {0.0, 1.0}
    dil = maximum_filter(m, size=9, mode="constant") > 0.5  # rows/cols 26..37
    np.testing.assert_array_equal(lm, dil[::8, ::8].astype(np.float32))  # 64/8: torch takes every 8th pixel
    assert lm[4, 4] == 1.0 and lm.sum() == 1.0


def test_blend_in_keeps_inside_and_noises_outside(key):
    z = jax.random.normal(key, (8, 8, 4))
    bg = jax.random.normal(jax.random.PRNGKey(1), (8, 8, 4))
    mask = jnp.zeros((8, 8)).at[2:5, 2:6].set(1.0)
    k2 = jax.random.PRNGKey(7)
    out = blend_in(z, bg, mask, jnp.float32(0.3), k2)
    n = jax.random.normal(k2, bg.shape)
    inside = np.asarray(mask, bool)
    np.testing.assert_array_equal(np.asarray(out)[inside], np.asarray(z)[inside])
    np.testing.assert_allclose(np.asarray(out)[~inside], np.asarray(noise_to_level(bg, n, 0.3))[~inside], rtol=0, atol=0)
    # clean level: the background is copied exactly
    out1 = blend_in(z, bg, mask, jnp.float32(1.0), k2)
    np.testing.assert_array_equal(np.asarray(out1)[~inside], np.asarray(bg)[~inside])


def test_inpaint_fills_hole_and_keeps_outside(rng):
    yy, xx = np.mgrid[0:48, 0:48].astype(np.float32) / 47.0
    img = np.stack([yy, xx, 0.5 * (yy + xx)], -1).astype(np.float32)
    photo = img.copy()
    photo[18:30, 18:30] = [1.0, 0.0, 1.0]  # the "object"
    mask = np.zeros((48, 48), np.float32)
    mask[20:28, 20:28] = 1.0
    out = inpaint_background(photo, mask, dilation=5)
    hole = maximum_filter(mask, size=5) > 0.5
    np.testing.assert_array_equal(out[~hole], photo[~hole])
    # a linear ramp is biharmonic: the fill recovers it closely
    assert np.abs(out[hole] - img[hole]).max() < 0.02


def test_inpaint_errors():
    with pytest.raises(InputError, match="mask shape"):
        inpaint_background(np.zeros((4, 4, 3)), np.zeros((5, 4)))
    with pytest.raises(InputError, match="unknown inpainting"):
        inpaint_background(np.zeros((4, 4, 3)), np.zeros((4, 4)), method="lama")
    with pytest.raises(InputError, match="whole image"):
        inpaint_background(np.zeros((4, 4, 3)), np.ones((4, 4)), dilation=1)
