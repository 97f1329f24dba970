"""DINO, CLIP-I and D-RMSE: properties (identity, symmetry, batching) and end-to-end reference parity."""

import jax.numpy as jnp
import numpy as np
import pytest
import torch
from PIL import Image
from transformers import CLIPImageProcessor, DPTImageProcessor, ViTImageProcessor
from transformers.image_utils import PILImageResampling

from sculptjax.errors import ConfigError, InputError, WeightsError
from sculptjax.metrics import clip_i_score, d_rmse, depth_rmse, dino_score
from sculptjax.metrics.preprocess import IMAGENET_MEAN, IMAGENET_STD

SCORES = {"dino": dino_score, "clip": clip_i_score, "midas": d_rmse}


def _images(rng, n, sizes=((40, 56), (33, 33), (64, 48))):
    return [rng.integers(0, 256, sizes[i % len(sizes)] + (3,), dtype=np.uint8) for i in range(n)]


@pytest.mark.parametrize("kind", ["dino", "clip", "midas"])
def test_identity_symmetry_batching(tiny_models, rng, kind):
    f0, model = SCORES[kind], tiny_models[kind]

    def f(x, y, m):  # batch_size 2: every call below runs one compiled batch shape
        return f0(x, y, m, batch_size=2)

    a, b = _images(rng, 3), _images(rng, 3)
    same = f(a, a, model)
    if kind == "midas":
        np.testing.assert_array_equal(same, 0.0)  # both sides are the same batches: equal bits
    else:
        np.testing.assert_allclose(same, 1.0, atol=1e-6)
    # Exact by construction: each side runs in its own batches, so swapping the arguments swaps
    # the embeddings / depth maps bit for bit, and the cosine / RMSE is symmetric in them.
    np.testing.assert_array_equal(f(a, b, model), f(b, a, model))
    ab = f(a, b, model)
    single = np.array([f(x, y, model) for x, y in zip(a, b)])
    assert isinstance(f(a[0], b[0], model), float)
    if kind == "midas":
        # A batch of 1 is another compiled program, whose float32 depths differ from the batched
        # ones by a few ulps of the depth scale (the processor's FMA and reduction paths). RMSE is
        # 1-Lipschitz in each map (|rmse(x, y) - rmse(x', y')| <= rms(x - x') + rms(y - y')), so
        # the bound is absolute, in units of the depth magnitude: 2 maps * 1e-5 relative each.
        _, dc, de = f0(a, b, model, batch_size=2, return_depths=True)
        scale = max(np.abs(dc).max(), np.abs(de).max())
        np.testing.assert_allclose(ab, single, rtol=0, atol=2e-5 * scale)
        assert np.all(ab > 0)
    else:
        # Cosines of float32 embeddings from another batch shape: 1e-5 absolute is ~100 ulps of
        # float32 at 1, the accumulated rounding of a few hundred-term dot products.
        np.testing.assert_allclose(ab, single, rtol=0, atol=1e-5)
        assert np.all(ab < 1 - 1e-4)  # different images are told apart


def test_folder_paths_and_files(tiny_folders, tiny_models, rng, tmp_path):
    paths, _ = tiny_folders
    a, b = _images(rng, 2), _images(rng, 2)
    files = []
    for i, im in enumerate(a):
        Image.fromarray(im).save(tmp_path / f"{i}.png")
        files.append(str(tmp_path / f"{i}.png"))
    from_arrays = dino_score(a, b, tiny_models["dino"])
    # Same pixels and weights through the same program: equal to float32 rounding of the loader.
    np.testing.assert_allclose(dino_score(files, b, paths["dino"]), from_arrays, rtol=1e-6)
    # A batch of one is another compiled program: cosines agree to float32 accumulation (see above).
    np.testing.assert_allclose(dino_score(np.stack([a[0]]), np.stack([b[0]]), tiny_models["dino"]),
                               from_arrays[:1], rtol=0, atol=1e-5)


def test_bad_input(tiny_folders, tiny_models, rng):
    paths, _ = tiny_folders
    a = _images(rng, 3)
    with pytest.raises(InputError, match="3 image.*2"):
        clip_i_score(a, a[:2], tiny_models["clip"])
    with pytest.raises(ConfigError, match="ViTModel"):
        dino_score(a, a, tiny_models["clip"])
    with pytest.raises(WeightsError, match="clip_vision_model"):
        dino_score(a, a, paths["clip"])
    with pytest.raises(InputError, match="zero size"):
        d_rmse(np.zeros((0, 4, 3), np.uint8), a[0], tiny_models["midas"])
    with pytest.raises(ConfigError, match="scaling"):
        d_rmse(a[0], a[0], tiny_models["midas"], scaling="log")


def test_depth_scalings(rng):
    dc = jnp.asarray(rng.uniform(1, 5, (2, 16, 16)).astype(np.float32))
    de = 2.5 * dc + 3.0  # same geometry, other scale and shift
    raw = np.asarray(depth_rmse(dc, de, "raw"))
    np.testing.assert_allclose(raw, np.sqrt(np.mean((np.asarray(dc) - np.asarray(de)) ** 2, axis=(1, 2))), rtol=1e-6)
    for s in ("normalized", "aligned"):
        np.testing.assert_allclose(np.asarray(depth_rmse(dc, de, s)), 0.0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(depth_rmse(dc, 2.5 * dc, "max255")), 0.0, atol=1e-4)
    other = jnp.asarray(rng.uniform(1, 5, (2, 16, 16)).astype(np.float32))
    for s in ("raw", "normalized", "max255"):
        np.testing.assert_allclose(depth_rmse(dc, other, s), depth_rmse(other, dc, s), rtol=1e-6)


def _cos(u, v):
    return np.sum(u * v, -1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))


def test_scores_match_transformers_pipelines(tiny_folders, tiny_models, rng):
    """Reference: transformers processor + torch model, the way a researcher would compute them."""
    _, refs = tiny_folders
    a, b = _images(rng, 2, ((61, 47), (50, 70))), _images(rng, 2, ((45, 45), (39, 80)))
    with torch.no_grad():
        vp = ViTImageProcessor(size={"shortest_edge": 37}, do_center_crop=True, crop_size={"height": 32, "width": 32},
                               resample=PILImageResampling.BICUBIC, image_mean=list(IMAGENET_MEAN),
                               image_std=list(IMAGENET_STD))
        e = lambda ims: refs["dino"](vp(ims, return_tensors="pt")["pixel_values"]).last_hidden_state[:, 0].numpy()
        np.testing.assert_allclose(dino_score(a, b, tiny_models["dino"]), _cos(e(a), e(b)), atol=2e-3)
        cp = CLIPImageProcessor(size={"shortest_edge": 32}, crop_size={"height": 32, "width": 32})
        e = lambda ims: refs["clip"](cp(ims, return_tensors="pt")["pixel_values"]).image_embeds.numpy()
        np.testing.assert_allclose(clip_i_score(a, b, tiny_models["clip"]), _cos(e(a), e(b)), atol=2e-3)
        dp = DPTImageProcessor(size={"height": 32, "width": 32})
        d = lambda ims: refs["midas"](dp(ims, return_tensors="pt")["pixel_values"]).predicted_depth.numpy()
        want = np.sqrt(np.mean((d(a) - d(b)) ** 2, axis=(1, 2)))
        np.testing.assert_allclose(d_rmse(a, b, tiny_models["midas"]), want, rtol=2e-2)
