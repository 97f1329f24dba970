"""The shared strict torch -> flax converter: layouts, round trip, and loud failures."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from sculptjax.errors import WeightsError
from sculptjax.models.convert import flax_to_torch, torch_key_to_flax_path, torch_to_flax


class _TorchNet(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.conv = torch.nn.Conv2d(3, 5, 3, padding=1)
        self.blocks = torch.nn.ModuleList([torch.nn.Linear(5, 7), torch.nn.Linear(7, 2)])
        self.norm = torch.nn.GroupNorm(1, 5)
        self.emb = torch.nn.Embedding(4, 5)


class _FlaxNet(nn.Module):
    @nn.compact
    def __call__(self, x, ids):
        x = nn.Conv(5, (3, 3), padding=((1, 1), (1, 1)), name="conv")(x)
        x = nn.GroupNorm(num_groups=1, epsilon=1e-5, name="norm")(x)
        x = x + nn.Embed(4, 5, name="emb")(ids)[:, None, None, :]
        x = nn.Dense(7, name="blocks_0")(x)
        return nn.Dense(2, name="blocks_1")(x)


def _template():
    x = jnp.zeros((1, 6, 6, 3))
    ids = jnp.zeros((1,), jnp.int32)
    return jax.eval_shape(_FlaxNet().init, jax.random.PRNGKey(0), x, ids)["params"]


def test_key_mapping():
    assert torch_key_to_flax_path("down_blocks.0.resnets.1.conv1.weight") == (
        "down_blocks_0", "resnets_1", "conv1", "weight")


def test_forward_parity_and_round_trip(rng):
    torch.manual_seed(0)
    tnet = _TorchNet()
    sd = tnet.state_dict()
    params = torch_to_flax(sd, _template(), file="net.safetensors")
    x = rng.standard_normal((2, 6, 6, 3)).astype(np.float32)
    ids = np.array([1, 3], np.int32)
    ours = _FlaxNet().apply({"params": params}, jnp.asarray(x), jnp.asarray(ids))
    with torch.no_grad():
        h = tnet.norm(tnet.conv(torch.from_numpy(x).permute(0, 3, 1, 2)))
        h = h + tnet.emb(torch.from_numpy(ids).long())[:, :, None, None]
        ref = tnet.blocks[1](tnet.blocks[0](h.permute(0, 2, 3, 1))).numpy()
    np.testing.assert_allclose(np.asarray(ours), ref, rtol=1e-5, atol=1e-5)
    back = flax_to_torch(params, sd)
    assert set(back) == set(sd)
    for k in sd:
        np.testing.assert_array_equal(back[k], sd[k].numpy())


@pytest.mark.parametrize("mutate,word", [
    (lambda sd: sd.pop("blocks.1.bias"), "missing"),
    (lambda sd: sd.__setitem__("extra.weight", torch.zeros(2)), "unexpected"),
    (lambda sd: sd.__setitem__("conv.weight", torch.zeros(5, 3, 1, 1)), "mis-shaped"),
])
def test_errors_name_key_and_file(mutate, word):
    sd = dict(_TorchNet().state_dict())
    mutate(sd)
    with pytest.raises(WeightsError, match=word) as ei:
        torch_to_flax(sd, _template(), file="/x/model.safetensors")
    assert "/x/model.safetensors" in str(ei.value)
    assert any(k in str(ei.value) for k in ("blocks.1.bias", "extra.weight", "conv.weight"))


def test_key_map_and_dtype():
    sd = {"text_model." + k: v for k, v in _TorchNet().state_dict().items()}
    sd["text_model.position_ids"] = torch.arange(4)
    params = torch_to_flax(sd, _template(), key_map=lambda k: k.removeprefix("text_model."),
                           ignore=[r"position_ids"], dtype=jnp.bfloat16)
    assert params["conv"]["kernel"].dtype == jnp.bfloat16
    assert params["conv"]["kernel"].shape == (3, 3, 3, 5)
