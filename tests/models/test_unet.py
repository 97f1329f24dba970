"""UNet2DCondition vs diffusers' UNet2DConditionModel on tiny random configs (save_pretrained ->
load_unet), and the loader's error paths."""

import json

import jax.numpy as jnp
import numpy as np
import pytest
import torch
from diffusers import UNet2DConditionModel

from sculptjax.errors import ConfigError, MissingWeightsError, WeightsError
from sculptjax.models.load_unet import load_unet
from test_unet_common import SD1_TINY, SDXL_SMALL, nchw, nhwc, perturb_, rel_err, sdxl_inputs, torch_added
from tests.models.fast_compile import jit

CASES = {
    "sd1": (SD1_TINY, 2, 8, 8),
    "zero123": (dict(SD1_TINY, in_channels=8), 1, 8, 8),
    # odd latent sizes: upsample to the skip's size. The small SDXL config has every SDXL feature
    # (text_time embedding, linear projections, several transformer layers and head sizes per
    # level, two downsamplings to reach an odd size); sd1 covers two layers per block
    "sdxl_odd": (SDXL_SMALL, 2, 10, 14),
}

pytestmark = pytest.mark.heavy  # collected first (tests/conftest.py)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    out = {}
    for name, (cfg, *_) in CASES.items():
        torch.manual_seed(0)
        m = perturb_(UNet2DConditionModel(**cfg))
        d = tmp_path_factory.mktemp(name)
        m.save_pretrained(d)
        out[name] = (m, d)
    return out


@pytest.mark.parametrize("name", list(CASES))
def test_unet_matches_diffusers(saved, name, rng):
    cfg, B, H, W = CASES[name]
    tm, d = saved[name]
    module, params = load_unet(d)
    x, t, ctx, added = sdxl_inputs(rng, B, H, W, cfg)
    ours = jit(lambda p, *a, **k: module.apply({"params": p}, *a, **k))(
        params, x, t, ctx, added_cond=added)
    with torch.no_grad():
        ref = tm(nchw(x), torch.from_numpy(t), torch.from_numpy(ctx), added_cond_kwargs=torch_added(added)).sample
    assert ours.shape == (B, H, W, cfg["out_channels"])
    assert rel_err(ours, nhwc(ref)) <= 1e-4


def test_scalar_timestep_and_bf16(saved, rng):
    tm, d = saved["sd1"]
    module, params = load_unet(d, dtype=jnp.bfloat16)
    assert params["conv_in"]["kernel"].dtype == jnp.bfloat16
    x, t, ctx, _ = sdxl_inputs(rng, 2, 8, 8, SD1_TINY)
    out = jit(lambda p, x, c: module.apply({"params": p}, x, 500.0, c))(
        params, jnp.asarray(x, jnp.bfloat16), jnp.asarray(ctx, jnp.bfloat16))
    with torch.no_grad():
        ref = tm(nchw(x), 500, torch.from_numpy(ctx)).sample
    assert out.dtype == jnp.bfloat16
    assert rel_err(np.asarray(out, np.float32), nhwc(ref)) < 5e-2  # bf16 has ~3 significant digits


def test_loader_errors(saved, tmp_path):
    _, d = saved["sd1"]
    with pytest.raises(MissingWeightsError, match="config.json"):
        load_unet(tmp_path)
    bad = tmp_path / "bad"
    bad.mkdir()
    cfg = json.loads((d / "config.json").read_text())
    cfg["down_block_types"] = ["FancyDownBlock2D", "DownBlock2D"]
    (bad / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ConfigError, match="FancyDownBlock2D") as ei:
        load_unet(bad)
    assert "config.json" in str(ei.value)
    # weights of the wrong shape: a config with wider blocks than the file
    cfg = json.loads((d / "config.json").read_text())
    cfg["cross_attention_dim"] = 16
    (bad / "config.json").write_text(json.dumps(cfg))
    (bad / "diffusion_pytorch_model.safetensors").symlink_to(d / "diffusion_pytorch_model.safetensors")
    with pytest.raises(WeightsError, match="mis-shaped") as ei:
        load_unet(bad)
    assert "attn2.to_k.weight" in str(ei.value) and "diffusion_pytorch_model.safetensors" in str(ei.value)
    # a pickle file is refused
    pk = tmp_path / "pk"
    pk.mkdir()
    (pk / "config.json").write_text((d / "config.json").read_text())
    torch.save({"a": torch.zeros(1)}, pk / "diffusion_pytorch_model.bin")
    with pytest.raises(WeightsError, match="pickle"):
        load_unet(pk)
