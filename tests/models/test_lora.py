"""LoRA: files written by diffusers/PEFT load and change the UNet output exactly as in diffusers
(with and without adapter metadata, per-module ranks/alphas); our own files load in diffusers;
merging is functional and trainable with optax."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
import torch
from diffusers import StableDiffusionXLPipeline, UNet2DConditionModel
from diffusers.utils import convert_state_dict_to_diffusers
from peft import LoraConfig
from peft.utils import get_peft_model_state_dict

from sculptjax.errors import WeightsError
from sculptjax.io.weights import save_safetensors
from sculptjax.models.load_unet import load_unet
from sculptjax.models.lora import init_lora, load_lora, merge_lora, save_lora
from test_unet_common import SDXL_SMALL, nchw, nhwc, perturb_, rel_err, sdxl_inputs, torch_added
from tests.models.fast_compile import jit

pytestmark = pytest.mark.heavy  # collected first (tests/conftest.py)


def _torch_eps(tm, x, t, ctx, added):
    with torch.no_grad():
        return nhwc(tm(nchw(x), torch.from_numpy(t), torch.from_numpy(ctx), added_cond_kwargs=torch_added(added)).sample)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    torch.manual_seed(0)
    base = perturb_(UNet2DConditionModel(**SDXL_SMALL))
    base_dir = tmp_path_factory.mktemp("base")
    base.save_pretrained(base_dir)
    tm = UNet2DConditionModel.from_pretrained(base_dir)
    cfg = LoraConfig(r=4, lora_alpha=8, target_modules=["to_q", "to_k", "to_v", "to_out.0"],
                     rank_pattern={"to_k": 2}, alpha_pattern={"to_v": 3.0}, init_lora_weights="gaussian")
    tm.add_adapter(cfg)
    g = torch.Generator().manual_seed(3)
    with torch.no_grad():
        for n, p in tm.named_parameters():
            if "lora_B" in n:
                p.copy_(torch.randn(p.shape, generator=g) * 0.05)
    layers = convert_state_dict_to_diffusers(get_peft_model_state_dict(tm))
    with_meta = tmp_path_factory.mktemp("lora_meta")
    StableDiffusionXLPipeline.save_lora_weights(with_meta, unet_lora_layers=layers,
                                                unet_lora_adapter_metadata=cfg.to_dict())
    no_meta = tmp_path_factory.mktemp("lora_plain")
    StableDiffusionXLPipeline.save_lora_weights(no_meta, unet_lora_layers=layers)
    module, params = load_unet(base_dir)
    f = jit(lambda p, x, t, c, a: module.apply({"params": p}, x, t, c, added_cond=a))
    return base_dir, with_meta, no_meta, module, params, f


@pytest.mark.parametrize("which", ["with_meta", "no_meta"])
def test_diffusers_lora_file_matches(setup, which, rng):
    base_dir, with_meta, no_meta, module, params, f = setup
    d = with_meta if which == "with_meta" else no_meta
    ref_model = UNet2DConditionModel.from_pretrained(base_dir)
    ref_model.load_lora_adapter(str(d), prefix="unet", weight_name="pytorch_lora_weights.safetensors")
    x, t, ctx, added = sdxl_inputs(rng, 2, 8, 8, SDXL_SMALL)
    lora = load_lora(d, {"unet": params})["unet"]
    n_adapters = sum(1 for n, _ in ref_model.named_modules() if n.endswith(("to_q", "to_k", "to_v", "to_out.0")))
    assert len(lora.weights) == n_adapters == 4 * 2 * 11  # q,k,v,out of attn1/attn2 in 11 transformer blocks
    ours = f(merge_lora(params, lora), x, t, ctx, added)
    ref = _torch_eps(ref_model, x, t, ctx, added)
    base = f(params, x, t, ctx, added)
    assert rel_err(base, ref) > 1e-3  # the adapter changes the output...
    assert rel_err(ours, ref) <= 1e-4  # ...exactly as in diffusers
    scales = {float(s) for s in lora.scales.values()}
    assert scales == ({2.0, 4.0, 0.75} if which == "with_meta" else {1.0})


def test_our_file_loads_in_diffusers_and_training(setup, tmp_path, rng, key):
    base_dir, _, _, module, params, f = setup
    x, t, ctx, added = sdxl_inputs(rng, 2, 8, 8, SDXL_SMALL)
    lora = init_lora(key, params, rank=2, alpha=4.0)
    np.testing.assert_array_equal(f(merge_lora(params, lora), x, t, ctx, added), f(params, x, t, ctx, added))
    # PEFT's init: down ~ U(-1/sqrt(fan_in), 1/sqrt(fan_in)) per adapter, drawn apart; up zeros
    downs = [np.asarray(w["down"]) for w in lora.weights.values()]
    scaled = np.concatenate([(d * np.sqrt(d.shape[0])).ravel() for d in downs])
    assert np.abs(scaled).max() <= 1.0 and abs(scaled.std() - 1 / np.sqrt(3)) < 0.02 and abs(scaled.mean()) < 0.02
    assert len({d.ravel()[:4].tobytes() for d in downs}) == len(downs) > 1
    assert all(not np.asarray(w["up"]).any() for w in lora.weights.values())
    target = jnp.asarray(rng.standard_normal(x.shape).astype(np.float32))

    opt = optax.adam(1e-2)

    def loss(w, params, x, t, ctx, added, target):
        eps = module.apply({"params": merge_lora(params, lora.replace(weights=w))}, x, t, ctx, added_cond=added)
        return jnp.mean(jnp.square(eps - target))

    def train_step(w, state, *data):
        """(loss and gradient at w, w and state after one Adam step): one compiled program."""
        l, g = jax.value_and_grad(loss)(w, *data)
        with jax.numpy_dtype_promotion("standard"):  # optax mixes python floats and int32 counts
            upd, state = opt.update(g, state)
            return l, g, optax.apply_updates(w, upd), state

    step = jit(train_step)
    data = (params, x, t, ctx, added, target)
    w, state = lora.weights, opt.init(lora.weights)
    l0, g, w, state = step(w, state, *data)
    assert any(float(jnp.abs(v["up"]).max()) > 0 for v in g.values())  # gradients reach the up matrices
    for _ in range(2):
        _, _, w, state = step(w, state, *data)
    assert float(step(w, state, *data)[0]) < float(l0)  # the loss after three Adam steps
    trained = lora.replace(weights=w)
    save_lora(tmp_path / "ours.safetensors", {"unet": trained})
    ref_model = UNet2DConditionModel.from_pretrained(base_dir)
    ref_model.load_lora_adapter(str(tmp_path), prefix="unet", weight_name="ours.safetensors")
    ours = f(merge_lora(params, trained), x, t, ctx, added)
    assert rel_err(ours, _torch_eps(ref_model, x, t, ctx, added)) <= 1e-4
    # the global scale is traced: 0 gives the base model back
    np.testing.assert_allclose(f(merge_lora(params, trained, 0.0), x, t, ctx, added), f(params, x, t, ctx, added),
                               atol=1e-6)


def test_bad_lora_files(setup, tmp_path):
    _, with_meta, _, _, params, _ = setup
    save_safetensors(tmp_path / "k.safetensors", {"lora_unet_down_blocks_0_attn.lora_down.weight": np.zeros((2, 4))})
    with pytest.raises(WeightsError, match="kohya"):
        load_lora(tmp_path / "k.safetensors", {"unet": params})
    save_safetensors(tmp_path / "m.safetensors", {"unet.up_blocks.7.attn1.to_q.lora_A.weight": np.zeros((2, 4)),
                                                  "unet.up_blocks.7.attn1.to_q.lora_B.weight": np.zeros((4, 2))})
    with pytest.raises(WeightsError, match="up_blocks.7"):
        load_lora(tmp_path / "m.safetensors", {"unet": params})
    with pytest.raises(WeightsError, match="text_encoder"):
        sd_path = with_meta / "pytorch_lora_weights.safetensors"
        from sculptjax.io.weights import load_safetensors
        sd = load_safetensors(sd_path)
        sd["text_encoder.text_model.encoder.layers.0.self_attn.q_proj.lora_linear_layer.down.weight"] = np.zeros((2, 4))
        save_safetensors(tmp_path / "te.safetensors", sd)
        load_lora(tmp_path / "te.safetensors", {"unet": params})

