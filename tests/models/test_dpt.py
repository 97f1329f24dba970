"""DPT (MiDaS) parity with transformers' DPTForDepthEstimation, plain and hybrid (BiT backbone)."""

import jax.numpy as jnp
import numpy as np
import pytest
import torch

from sculptjax.errors import InputError, MissingWeightsError, WeightsError
from sculptjax.models import load_midas
from tests.metrics.helpers import dpt_folder, rel_err, vit_folder
from tests.models.fast_compile import jit


CONFIGS = {
    "large-like": dict(),
    "hybrid": dict(hybrid=True),
    "hybrid-preact-nopad": dict(hybrid=True, backbone_config=dict(layer_type="preactivation", global_padding=None,
                                                                  embedding_dynamic_padding=False)),
    "readout-add-batchnorm": dict(readout_type="add", use_batch_norm_in_fusion_residual=True),
    "readout-ignore-projection": dict(readout_type="ignore", add_projection=True, fusion_hidden_size=256),
}


def _depth(module, params, x):
    fwd = jit(lambda p, a: module.apply({"params": p}, a))
    return np.asarray(fwd(params, jnp.asarray(x.transpose(0, 2, 3, 1))))


@pytest.mark.parametrize("name", list(CONFIGS))
def test_dpt_matches_transformers(tmp_path, rng, name):
    m = dpt_folder(tmp_path, **CONFIGS[name])
    module, params = load_midas(tmp_path)
    s = m.config.image_size  # the reference hybrid accepts only its configured size
    x = rng.standard_normal((2, 3, s, s)).astype(np.float32)
    with torch.no_grad():
        ref = m(torch.from_numpy(x)).predicted_depth.numpy()
    assert (ref > 0).mean() > 0.02  # the final ReLU leaves a non-trivial output to compare
    out = _depth(module, params, x)
    assert out.shape == ref.shape
    assert rel_err(out, ref) < 1e-4


def test_plain_dpt_other_size_matches(tmp_path, rng):
    m = dpt_folder(tmp_path)
    module, params = load_midas(tmp_path)
    x = rng.standard_normal((1, 3, 48, 48)).astype(np.float32)  # position table resampled bilinearly
    with torch.no_grad():
        ref = m(torch.from_numpy(x)).predicted_depth.numpy()
    assert rel_err(_depth(module, params, x), ref) < 1e-4


def test_dpt_bad_input_and_folders(tmp_path):
    dpt_folder(tmp_path / "dpt", hybrid=True)
    module, params = load_midas(tmp_path / "dpt")
    with pytest.raises(InputError, match="divisible by 16"):
        module.apply({"params": params}, jnp.zeros((1, 40, 64, 3)))
    vit_folder(tmp_path / "vit")
    with pytest.raises(WeightsError, match="'vit' model"):
        load_midas(tmp_path / "vit")
    with pytest.raises(MissingWeightsError, match="Intel/dpt-hybrid-midas"):
        load_midas(tmp_path / "absent")
