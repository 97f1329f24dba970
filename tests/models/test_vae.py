"""AutoencoderKL parity with diffusers (tiny random config, save_pretrained -> load_vae)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch
from diffusers import AutoencoderKL as TorchVAE

from sculptjax.errors import ConfigError, MissingWeightsError, WeightsError
from sculptjax.models.vae import from_diffusion_latent, load_vae, to_diffusion_latent, vae_decode, vae_encode
from sculptjax.models.vae_tiling import vae_tiled_decode
from tests.models.fast_compile import jit


def _rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def _nhwc(t):
    return t.detach().permute(0, 2, 3, 1).numpy()


@pytest.fixture(scope="module")
def tiny_vae(tmp_path_factory):
    torch.manual_seed(0)
    ref = TorchVAE(in_channels=3, out_channels=3, down_block_types=("DownEncoderBlock2D",) * 3,
                   up_block_types=("UpDecoderBlock2D",) * 3, block_out_channels=(16, 32, 32), layers_per_block=2,
                   latent_channels=4, norm_num_groups=8, sample_size=32, scaling_factor=0.13025).eval()
    # random norms/biases too, so that no parameter is at an identity value a bug could hide behind
    with torch.no_grad():
        for name, p in ref.named_parameters():
            if "norm" in name or name.endswith("bias"):
                p.add_(0.1 * torch.randn_like(p))
    d = tmp_path_factory.mktemp("vae")
    ref.save_pretrained(d)
    return ref, d


@pytest.fixture(scope="module")
def coders(tiny_vae):
    """(module, params, jitted encode, jitted decode) of the tiny VAE; the tests share the programs."""
    module, params = load_vae(tiny_vae[1])
    return module, params, jit(lambda p, x: vae_encode(module, p, x)), jit(lambda p, z: vae_decode(module, p, z))


def test_encode_decode_match_diffusers(tiny_vae, coders, rng):
    ref, d = tiny_vae
    module, params, encode, decode = coders
    x = rng.uniform(-1, 1, (2, 32, 48, 3)).astype(np.float32)
    with torch.no_grad():
        post = ref.encode(torch.from_numpy(x).permute(0, 3, 1, 2)).latent_dist
    ours = encode(params, jnp.asarray(x))
    assert _rel(ours.mean, _nhwc(post.mean)) <= 1e-4
    assert _rel(ours.logvar, _nhwc(post.logvar)) <= 1e-4
    z = rng.standard_normal((2, 8, 12, 4)).astype(np.float32)
    with torch.no_grad():
        img = ref.decode(torch.from_numpy(z).permute(0, 3, 1, 2)).sample
    out = decode(params, jnp.asarray(z))
    assert out.shape == (2, 32, 48, 3)
    assert _rel(out, _nhwc(img)) <= 1e-4


def test_sample_uses_explicit_key(coders, rng):
    _, params, encode, _ = coders
    # the shape of the parity test: its compiled encoder serves here too
    post = encode(params, jnp.asarray(rng.uniform(-1, 1, (2, 32, 48, 3)).astype(np.float32)))
    k = jax.random.PRNGKey(3)
    s1, s2, s3 = post.sample(k), post.sample(k), post.sample(jax.random.PRNGKey(4))
    np.testing.assert_array_equal(np.asarray(s1), np.asarray(s2))
    assert not np.allclose(np.asarray(s1), np.asarray(s3))
    expect = post.mean + post.std * jax.random.normal(k, post.mean.shape)
    np.testing.assert_allclose(np.asarray(s1), np.asarray(expect), rtol=1e-6, atol=1e-6)
    # KL against diffusers' formula
    with torch.no_grad():
        from diffusers.models.autoencoders.vae import DiagonalGaussianDistribution
        params_t = torch.cat([torch.from_numpy(np.asarray(post.mean)), torch.from_numpy(np.asarray(post.logvar))],
                             dim=-1).permute(0, 3, 1, 2)
        kl_ref = DiagonalGaussianDistribution(params_t).kl().numpy()
    np.testing.assert_allclose(np.asarray(post.kl()), kl_ref, rtol=1e-5)


def test_scaling_round_trip(tiny_vae, rng):
    _, d = tiny_vae
    module, _ = load_vae(d)
    z = jnp.asarray(rng.standard_normal((1, 4, 4, 4)).astype(np.float32))
    s = to_diffusion_latent(module.cfg, z)
    np.testing.assert_allclose(np.asarray(s), 0.13025 * np.asarray(z), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(from_diffusion_latent(module.cfg, s)), np.asarray(z), rtol=1e-6, atol=1e-7)


def test_tiled_decode_matches_diffusers_tiling(tmp_path, rng):
    torch.manual_seed(1)
    ref = TorchVAE(block_out_channels=(8, 16), down_block_types=("DownEncoderBlock2D",) * 2,
                   up_block_types=("UpDecoderBlock2D",) * 2, layers_per_block=1, norm_num_groups=4,
                   sample_size=32).eval()
    d = tmp_path
    ref.save_pretrained(d)
    module, params = load_vae(d)
    z = rng.standard_normal((1, 14, 14, 4)).astype(np.float32)  # tiles of 8 latents, stride 6, ragged edges
    ref.enable_tiling()
    ref.tile_sample_min_size, ref.tile_latent_min_size = 16, 8
    with torch.no_grad():
        img = ref.decode(torch.from_numpy(z).permute(0, 3, 1, 2)).sample
    ref.disable_tiling()
    out = vae_tiled_decode(module, params, jnp.asarray(z), tile_latent_size=8, tile_sample_size=16)
    assert out.shape == (1, 28, 28, 3)
    assert _rel(out, _nhwc(img)) <= 1e-4
    # tiling is an approximation of the full decode, not equal to it: make sure we did tile
    full = jit(lambda p, z: vae_decode(module, p, z))(params, jnp.asarray(z))
    assert _rel(out, full) > 1e-3


def test_bf16_and_legacy_names(tiny_vae, tmp_path, rng):
    ref, d = tiny_vae
    module, params = load_vae(d, dtype=jnp.bfloat16)
    assert all(p.dtype == jnp.bfloat16 for p in jax.tree_util.tree_leaves(params))
    # an old-format file (query/key/value/proj_attn) loads to the same parameters
    from sculptjax.io.weights import load_safetensors, save_safetensors
    sd = load_safetensors(d / "diffusion_pytorch_model.safetensors")
    old = {}
    for k, v in sd.items():
        for new, o in ((".to_q.", ".query."), (".to_k.", ".key."), (".to_v.", ".value."), (".to_out.0.", ".proj_attn.")):
            if ".attentions." in k:
                k = k.replace(new, o)
        old[k] = v
    (tmp_path / "config.json").write_text((d / "config.json").read_text())
    save_safetensors(tmp_path / "diffusion_pytorch_model.safetensors", old)
    _, p_old = load_vae(tmp_path)
    _, p_new = load_vae(d)
    for a, b in zip(jax.tree_util.tree_leaves(p_old), jax.tree_util.tree_leaves(p_new)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_bad_folders(tiny_vae, tmp_path):
    ref, d = tiny_vae
    with pytest.raises(MissingWeightsError, match="config.json"):
        load_vae(tmp_path)
    cfg = json.loads((d / "config.json").read_text())
    bad = tmp_path / "bad_block"
    bad.mkdir()
    (bad / "config.json").write_text(json.dumps(dict(cfg, down_block_types=["AttnDownEncoderBlock2D"] * 3)))
    with pytest.raises(ConfigError, match="AttnDownEncoderBlock2D"):
        load_vae(bad)
    from sculptjax.io.weights import load_safetensors, save_safetensors
    sd = load_safetensors(d / "diffusion_pytorch_model.safetensors")
    shp = tmp_path / "shape"
    shp.mkdir()
    (shp / "config.json").write_text(json.dumps(cfg))
    sd2 = dict(sd)
    sd2["decoder.conv_in.weight"] = np.zeros((5, 4, 3, 3), np.float32)
    save_safetensors(shp / "diffusion_pytorch_model.safetensors", sd2)
    with pytest.raises(WeightsError, match=r"decoder\.conv_in\.weight.*diffusion_pytorch_model|diffusion_pytorch_model.*decoder\.conv_in\.weight"):
        load_vae(shp)
    sd3 = {k: v for k, v in sd.items() if k != "encoder.conv_out.bias"}
    save_safetensors(shp / "diffusion_pytorch_model.safetensors", sd3)
    with pytest.raises(WeightsError, match=r"missing.*encoder\.conv_out\.bias"):
        load_vae(shp)
    pk = tmp_path / "pickle"
    pk.mkdir()
    (pk / "config.json").write_text(json.dumps(cfg))
    torch.save(ref.state_dict(), pk / "diffusion_pytorch_model.bin")
    with pytest.raises(WeightsError, match="pickle"):
        load_vae(pk)
    _, params = load_vae(pk, allow_pickle=True)
    assert params["decoder"]["conv_in"]["kernel"].shape == (3, 3, 4, 32)
