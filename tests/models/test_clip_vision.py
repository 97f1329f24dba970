"""CLIP vision tower + projection parity with transformers through save_pretrained -> load_clip_vision."""

import jax.numpy as jnp
import numpy as np
import pytest
import torch

from sculptjax.errors import MissingWeightsError, WeightsError
from sculptjax.models import load_clip_vision
from tests.metrics.helpers import clip_folder, dpt_folder, rel_err
from tests.models.fast_compile import jit


def _embed(module, params, x):
    return np.asarray(jit(module.embed)(params, jnp.asarray(x.transpose(0, 2, 3, 1))))


@pytest.mark.parametrize("hw", [(32, 32), (40, 48)])
def test_clip_vision_matches_transformers(tmp_path, rng, hw):
    m = clip_folder(tmp_path)
    module, params = load_clip_vision(tmp_path)
    x = rng.standard_normal((2, 3) + hw).astype(np.float32)
    with torch.no_grad():
        out = m(torch.from_numpy(x), interpolate_pos_encoding=hw != (32, 32))
    # the projected embedding and the tower's last hidden state from one compiled program
    embed, hidden = jit(lambda p, x: (module.embed(p, x), module.apply({"params": p}, x)[1]))(
        params, jnp.asarray(x.transpose(0, 2, 3, 1)))
    assert rel_err(np.asarray(embed), out.image_embeds.numpy()) < 1e-4
    assert rel_err(np.asarray(hidden), out.last_hidden_state.numpy()) < 1e-4


def test_clip_vision_from_full_clip_folder(tmp_path, rng):
    m = clip_folder(tmp_path, full=True)
    module, params = load_clip_vision(tmp_path)
    x = rng.standard_normal((2, 3, 32, 32)).astype(np.float32)
    with torch.no_grad():
        ref = m.get_image_features(pixel_values=torch.from_numpy(x))
    ref = getattr(ref, "pooler_output", ref).numpy()
    assert rel_err(_embed(module, params, x), ref) < 1e-4


def test_clip_vision_rejects_dpt_folder(tmp_path):
    dpt_folder(tmp_path)
    with pytest.raises(WeightsError, match="'dpt' model"):
        load_clip_vision(tmp_path)


def test_clip_vision_missing_weights_message(tmp_path):
    with pytest.raises(MissingWeightsError, match="openai/clip-vit-base-patch32"):
        load_clip_vision(tmp_path / "absent")
