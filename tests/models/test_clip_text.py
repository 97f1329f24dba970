"""CLIP text encoders vs transformers (tiny random configs, save_pretrained -> load_text_encoder)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch
from transformers import CLIPTextConfig, CLIPTextModel, CLIPTextModelWithProjection

from sculptjax.errors import ConfigError, MissingWeightsError, WeightsError
from sculptjax.models.clip_text import clip_text_forward, load_text_encoder
from tests.models.fast_compile import jit


def _rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def _cfg(**kw):
    base = dict(vocab_size=300, hidden_size=32, intermediate_size=48, num_hidden_layers=3, num_attention_heads=4,
                max_position_embeddings=20, projection_dim=24, bos_token_id=298, eos_token_id=299, pad_token_id=1)
    base.update(kw)
    return CLIPTextConfig(**base)


def _randomise(model):
    torch.manual_seed(1)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "norm" in name or name.endswith("bias"):
                p.add_(0.2 * torch.randn_like(p))
    return model.eval()


def _ids(rng, eos, b=3, s=20, pad=1):
    ids = rng.integers(3, 290, (b, s))
    ids[:, 0] = 298
    for i, n in enumerate([5, 12, s - 1][:b]):
        ids[i, n] = eos
        ids[i, n + 1:] = pad if pad is not None else eos
    return ids


CASES = {
    # SD 1.x text encoder: quick_gelu, eos rule "first eos position"
    "clip_l": (CLIPTextModel, dict(hidden_act="quick_gelu")),
    # SDXL text_encoder_2: gelu, projection, padding with eos itself
    "bigG_proj": (CLIPTextModelWithProjection, dict(hidden_act="gelu")),
    # an old config with eos_token_id = 2: the pooled token is the argmax id
    "legacy_eos2": (CLIPTextModel, dict(eos_token_id=2)),
}


@pytest.mark.parametrize("name", list(CASES))
def test_matches_transformers(name, tmp_path, rng):
    cls, kw = CASES[name]
    ref = _randomise(cls(_cfg(**kw)))
    ref.save_pretrained(tmp_path)
    module, params = load_text_encoder(tmp_path)
    assert module.cfg.with_projection == (cls is CLIPTextModelWithProjection)
    eos = kw.get("eos_token_id", 299)
    ids = _ids(rng, 299, pad=None if name == "bigG_proj" else 1)
    if name == "legacy_eos2":
        ids[:, 0] = 5
        ids[0, 7] = 299  # the largest id marks the pooled position under the legacy rule
    with torch.no_grad():
        r = ref(torch.from_numpy(ids), output_hidden_states=True)
    o = jit(lambda p, i: clip_text_forward(module, p, i))(params, jnp.asarray(ids, jnp.int32))
    assert len(o.hidden_states) == len(r.hidden_states) == 4
    for a, b in zip(o.hidden_states, r.hidden_states):
        assert _rel(a, b.numpy()) <= 1e-4
    assert _rel(o.last_hidden_state, r.last_hidden_state.numpy()) <= 1e-4
    if cls is CLIPTextModelWithProjection:
        assert _rel(o.text_embeds, r.text_embeds.numpy()) <= 1e-4
        with torch.no_grad():
            pooled_ref = ref.text_model(torch.from_numpy(ids)).pooler_output.numpy()
    else:
        assert o.text_embeds is None
        pooled_ref = r.pooler_output.numpy()
    assert _rel(o.pooler_output, pooled_ref) <= 1e-4


def test_attention_mask_matches(tmp_path, rng):
    ref = _randomise(CLIPTextModel(_cfg()))
    ref.save_pretrained(tmp_path)
    module, params = load_text_encoder(tmp_path)
    ids = _ids(rng, 299)
    mask = (np.arange(20)[None] <= np.array([5, 12, 19])[:, None]).astype(np.int64)
    with torch.no_grad():
        r = ref(torch.from_numpy(ids), attention_mask=torch.from_numpy(mask))
    o = jit(lambda p, i, m: clip_text_forward(module, p, i, m))(params, jnp.asarray(ids, jnp.int32),
                                                                 jnp.asarray(mask, jnp.int32))
    valid = mask.astype(bool)
    a, b = np.asarray(o.last_hidden_state)[valid], r.last_hidden_state.numpy()[valid]
    assert _rel(a, b) <= 1e-4


def test_both_key_forms_and_bad_files(tmp_path, rng):
    from sculptjax.io.weights import load_safetensors, save_safetensors

    ref = _randomise(CLIPTextModel(_cfg()))
    ref.save_pretrained(tmp_path / "new")
    sd = load_safetensors(tmp_path / "new" / "model.safetensors")
    assert not any(k.startswith("text_model.") for k in sd)  # transformers 5 form
    old = tmp_path / "old"
    old.mkdir()
    (old / "config.json").write_text((tmp_path / "new" / "config.json").read_text())
    legacy = {"text_model." + k: v for k, v in sd.items()}
    legacy["text_model.embeddings.position_ids"] = np.arange(20, dtype=np.int64)[None]  # old buffer
    save_safetensors(old / "model.safetensors", legacy)
    _, p_new = load_text_encoder(tmp_path / "new")
    _, p_old = load_text_encoder(old)
    for a, b in zip(jax.tree_util.tree_leaves(p_new), jax.tree_util.tree_leaves(p_old)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # pipeline folder: the subfolder is found
    _, p_sub = load_text_encoder(tmp_path, subfolder="new")
    # mis-shaped key, named with the file
    bad = dict(legacy)
    bad["text_model.encoder.layers.1.mlp.fc1.weight"] = np.zeros((47, 32), np.float32)
    save_safetensors(old / "model.safetensors", bad)
    with pytest.raises(WeightsError, match=r"layers\.1\.mlp\.fc1\.weight.*model\.safetensors|model\.safetensors.*layers\.1\.mlp\.fc1"):
        load_text_encoder(old)
    # a projection weight in a CLIPTextModel folder is unexpected
    bad = dict(legacy, **{"text_projection.weight": np.zeros((24, 32), np.float32)})
    save_safetensors(old / "model.safetensors", bad)
    with pytest.raises(WeightsError, match="unexpected.*text_projection"):
        load_text_encoder(old)
    with pytest.raises(MissingWeightsError, match="config.json"):
        load_text_encoder(tmp_path / "nothing_here_dir" if (tmp_path / "nothing_here_dir").mkdir() is None else None)
    cfg = json.loads((tmp_path / "new" / "config.json").read_text())
    (old / "config.json").write_text(json.dumps(dict(cfg, architectures=["CLIPVisionModel"])))
    with pytest.raises(ConfigError, match="CLIPVisionModel"):
        load_text_encoder(old)


def test_too_long_ids_raise(tmp_path):
    ref = _randomise(CLIPTextModel(_cfg()))
    ref.save_pretrained(tmp_path)
    module, params = load_text_encoder(tmp_path)
    with pytest.raises(ConfigError, match="truncation"):
        clip_text_forward(module, params, jnp.zeros((1, 21), jnp.int32))
