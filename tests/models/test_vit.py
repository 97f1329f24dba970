"""ViT (DINO) parity with transformers' ViTModel through save_pretrained -> load_dino."""

import json

import jax.numpy as jnp
import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from sculptjax.errors import MissingWeightsError, WeightsError
from sculptjax.models import load_dino
from tests.metrics.helpers import clip_folder, rel_err, vit_folder
from tests.models.fast_compile import jit


def _ref(m, x, interpolate=False):
    with torch.no_grad():
        return m(torch.from_numpy(x), interpolate_pos_encoding=interpolate).last_hidden_state.numpy()


# one program per (config, input shape): the tests load equal configs from several folders
_forward = jit(lambda module, params, x: module.apply({"params": params}, x), static_argnums=0)


def _ours(module, params, x):
    return np.asarray(_forward(module, params, jnp.asarray(x.transpose(0, 2, 3, 1))))


@pytest.mark.parametrize("hw", [(32, 32), (48, 40), (24, 24)])
def test_vit_matches_transformers(tmp_path, rng, hw):
    m = vit_folder(tmp_path)
    module, params = load_dino(tmp_path)
    x = rng.standard_normal((2, 3) + hw).astype(np.float32)
    # transformers only resamples the position table when asked; ours does it whenever the grid differs
    assert rel_err(_ours(module, params, x), _ref(m, x, interpolate=hw != (32, 32))) < 1e-4


def test_vit_accepts_in_memory_names_and_task_prefix(tmp_path, rng):
    m = vit_folder(tmp_path / "disk")
    x = rng.standard_normal((1, 3, 32, 32)).astype(np.float32)
    want = _ref(m, x)
    # transformers-5 in-memory names (layers.N.attention.q_proj, mlp.fc1, ...)
    mem = {k: v.contiguous() for k, v in m.state_dict().items()}
    assert any(".q_proj." in k for k in mem)
    for sub, sd in (("mem", mem), ("head", {"vit." + k: v for k, v in mem.items()})):
        d = tmp_path / sub
        d.mkdir()
        (d / "config.json").write_text((tmp_path / "disk" / "config.json").read_text())
        save_file(sd, str(d / "model.safetensors"))
        module, params = load_dino(d)
        assert rel_err(_ours(module, params, x), want) < 1e-4


def test_dino_rejects_other_model_types(tmp_path):
    clip_folder(tmp_path)
    with pytest.raises(WeightsError, match="clip_vision_model"):
        load_dino(tmp_path)


def test_dino_missing_weights_message(tmp_path):
    with pytest.raises(MissingWeightsError, match="facebook/dino-vits16") as e:
        load_dino(tmp_path / "nowhere")
    assert "config.json" in str(e.value) and "model.safetensors" in str(e.value)
    (tmp_path / "cfg_only").mkdir()
    (tmp_path / "cfg_only" / "config.json").write_text(json.dumps({"model_type": "vit"}))
    with pytest.raises(MissingWeightsError, match="no model.safetensors"):
        load_dino(tmp_path / "cfg_only")


def test_dino_names_missing_key(tmp_path):
    m = vit_folder(tmp_path / "a")
    sd = {k: v.contiguous() for k, v in m.state_dict().items() if "layernorm_after" not in k or ".1." not in k}
    d = tmp_path / "b"
    d.mkdir()
    (d / "config.json").write_text((tmp_path / "a" / "config.json").read_text())
    save_file(sd, str(d / "model.safetensors"))
    with pytest.raises(WeightsError, match=r"missing.*encoder\.layer\.1\.layernorm_after"):
        load_dino(d)


def test_dino_pickle_only_folder_needs_opt_in(tmp_path, rng):
    m = vit_folder(tmp_path / "a")
    d = tmp_path / "b"
    d.mkdir()
    (d / "config.json").write_text((tmp_path / "a" / "config.json").read_text())
    torch.save(m.state_dict(), d / "pytorch_model.bin")
    with pytest.raises(WeightsError, match="pickle"):
        load_dino(d)
    module, params = load_dino(d, allow_pickle=True)
    x = rng.standard_normal((1, 3, 32, 32)).astype(np.float32)
    assert rel_err(_ours(module, params, x), _ref(m, x)) < 1e-4


def test_dino_repo_id_from_local_hf_cache(tmp_path, monkeypatch, rng):
    snap = tmp_path / "hub" / "models--facebook--dino-vits16" / "snapshots" / "abc123"
    m = vit_folder(snap)
    (snap.parents[1] / "refs").mkdir()
    (snap.parents[1] / "refs" / "main").write_text("abc123")
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    module, params = load_dino()  # the default repo id, resolved offline
    x = rng.standard_normal((1, 3, 32, 32)).astype(np.float32)
    assert rel_err(_ours(module, params, x), _ref(m, x)) < 1e-4
