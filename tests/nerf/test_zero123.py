"""Zero-1-to-3 guidance vs a torch reference (diffusers UNet in_channels=8, transformers CLIP
vision, diffusers VAE, a torch Linear cc_projection), on a tiny random diffusers-format folder."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from sculptjax.errors import WeightsError
from sculptjax.nerf.sds import SDSConfig, ViewBatch
from sculptjax.nerf.zero123 import check_zero123_folder, clip_preprocess, load_zero123_guidance

D = 32  # cross-attention / CLIP projection width (768 in the real model; cc_projection is D+4 -> D)

pytestmark = pytest.mark.slow  # collected first (tests/conftest.py)


def _perturb(m, seed):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in m.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.05)
    return m.eval()


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    from diffusers import AutoencoderKL, UNet2DConditionModel
    from safetensors.torch import save_file
    from transformers import CLIPVisionConfig, CLIPVisionModelWithProjection

    root = tmp_path_factory.mktemp("zero123")
    torch.manual_seed(0)
    unet = _perturb(UNet2DConditionModel(
        sample_size=8, in_channels=8, out_channels=4, block_out_channels=(32, 64), layers_per_block=1,
        down_block_types=("CrossAttnDownBlock2D", "DownBlock2D"), up_block_types=("UpBlock2D", "CrossAttnUpBlock2D"),
        cross_attention_dim=D, attention_head_dim=4, norm_num_groups=8), 1)
    unet.save_pretrained(root / "unet")
    vae = _perturb(AutoencoderKL(in_channels=3, out_channels=3, down_block_types=("DownEncoderBlock2D",) * 3,
                                 up_block_types=("UpDecoderBlock2D",) * 3, block_out_channels=(16, 32, 32),
                                 layers_per_block=1, latent_channels=4, norm_num_groups=8, sample_size=32), 2)
    vae.save_pretrained(root / "vae")
    clip = _perturb(CLIPVisionModelWithProjection(CLIPVisionConfig(
        hidden_size=32, intermediate_size=48, num_hidden_layers=2, num_attention_heads=4, image_size=32,
        patch_size=8, projection_dim=D)), 3)
    clip.save_pretrained(root / "image_encoder")
    proj = torch.nn.Linear(D + 4, D)
    _perturb(proj, 4)
    (root / "cc_projection").mkdir()
    save_file({"projection.weight": proj.weight.detach().contiguous(), "projection.bias": proj.bias.detach().contiguous()},
              str(root / "cc_projection" / "diffusion_pytorch_model.safetensors"))
    (root / "cc_projection" / "config.json").write_text(json.dumps({"in_channel": D + 4, "out_channel": D}))
    return root, unet, vae, clip, proj


def _nchw(x):
    return torch.from_numpy(np.ascontiguousarray(np.transpose(np.asarray(x), (0, 3, 1, 2))))


@jax.jit
def _eps(guidance, x_t, t, views):
    return guidance.eps(x_t, t, views)


@jax.jit
def _sds_value_and_grad(guidance, images, views):
    """The SDS loss of ``images`` and its gradient, in one program (not op by op)."""
    return jax.value_and_grad(lambda im: guidance(im, views, jax.random.PRNGKey(0), 0))(images)


def test_guidance_matches_torch_reference(folder, rng):
    root, unet, vae, clip, proj = folder
    img = rng.uniform(0, 1, (48, 48, 3)).astype(np.float32)
    mask = np.zeros((48, 48), np.float32); mask[8:40, 12:36] = 1
    g = load_zero123_guidance(root, img, mask, elevation=5.0, azimuth=10.0, distance=3.8, guidance_scale=3.0,
                              sds=SDSConfig(resolution=32))
    # the input view as the guidance saw it (composited on white, resized to 32)
    rgb = jnp.asarray(img * mask[..., None] + 1 - mask[..., None])[None]
    rgb = jnp.clip(jax.image.resize(rgb, (1, 32, 32, 3), "linear", antialias=True), 0, 1)
    pix = clip_preprocess(rgb, 32)
    views = ViewBatch(jnp.array([30.0, -5.0]), jnp.array([100.0, -60.0]), jnp.array([3.8, 4.2]))
    x_t = rng.standard_normal((2, 8, 8, 4)).astype(np.float32)
    t = np.array([300, 720], np.int32)
    ours = np.asarray(_eps(g, jnp.asarray(x_t), jnp.asarray(t), views))

    with torch.no_grad():
        emb = clip(_nchw(pix)).image_embeds[:, None]                      # (1, 1, D)
        lat = vae.encode(_nchw(rgb * 2 - 1)).latent_dist.mode()           # (1, 4, 8, 8), unscaled
        ele, azi, dist = (torch.from_numpy(np.asarray(a)) for a in views)
        # threestudio zero123_guidance.get_cond
        T = torch.stack([torch.deg2rad((90 - ele) - (90 - 5.0)), torch.sin(torch.deg2rad(azi - 10.0)),
                         torch.cos(torch.deg2rad(azi - 10.0)), dist - 3.8], -1)[:, None, :]
        c = proj(torch.cat([emb.repeat(2, 1, 1), T], -1))
        cat = lat.repeat(2, 1, 1, 1)
        x_in = torch.cat([torch.cat([_nchw(x_t), torch.zeros_like(cat)], 1), torch.cat([_nchw(x_t), cat], 1)])
        ctx = torch.cat([torch.zeros_like(c), c])
        out = unet(x_in, torch.from_numpy(np.concatenate([t, t])), ctx).sample
        un, co = out.chunk(2)
        ref = (un + 3.0 * (co - un)).numpy().transpose(0, 2, 3, 1)
    err = np.abs(ours - ref).max() / np.abs(ref).max()
    assert err < 1e-4, err
    # the guidance differs between views (the pose is conditioned on) and the SDS loss is finite
    assert np.abs(ours[0] - ours[1]).max() > 1e-3
    images = jnp.asarray(rng.uniform(0, 1, (2, 16, 16, 3)), jnp.float32)
    loss, grad = _sds_value_and_grad(g, images, views)
    assert np.isfinite(float(loss)) and float(jnp.abs(grad).max()) > 0


def test_wrong_folders(folder, tmp_path):
    root, *_ = folder
    assert check_zero123_folder(root) == root
    (tmp_path / "unet").mkdir()
    with pytest.raises(WeightsError, match="missing vae/, image_encoder/, cc_projection/"):
        check_zero123_folder(tmp_path)
    for p in ("vae", "image_encoder", "cc_projection"):
        (tmp_path / p).mkdir()
    (tmp_path / "unet" / "config.json").write_text(json.dumps({"in_channels": 4}))
    with pytest.raises(WeightsError, match="in_channels=4"):
        check_zero123_folder(tmp_path)


def test_bf16_guidance_near_fp32_with_float32_gradients(folder, rng):
    """precision='bf16': the UNet, CLIP and VAE in bf16; eps, the SDS loss and the gradient that
    reaches the field's images stay float32, within bf16's few digits of the fp32 guidance."""
    root = folder[0]
    img = rng.uniform(0, 1, (48, 48, 3)).astype(np.float32)
    mask = np.zeros((48, 48), np.float32); mask[8:40, 12:36] = 1
    kw = dict(elevation=5.0, azimuth=10.0, distance=3.8, guidance_scale=3.0, sds=SDSConfig(resolution=32))
    g32 = load_zero123_guidance(root, img, mask, **kw)
    g16 = load_zero123_guidance(root, img, mask, precision="bf16", **kw)
    assert g16.unet.dtype == jnp.bfloat16 and g16.vae.dtype == jnp.bfloat16
    assert g16.clip_embed.dtype == g16.cond_latent.dtype == jnp.float32
    views = ViewBatch(jnp.array([30.0, -5.0]), jnp.array([100.0, -60.0]), jnp.array([3.8, 4.2]))
    x_t = jnp.asarray(rng.standard_normal((2, 8, 8, 4)), jnp.float32)
    t = jnp.array([300, 720], jnp.int32)
    e32, e16 = np.asarray(_eps(g32, x_t, t, views)), _eps(g16, x_t, t, views)
    assert e16.dtype == jnp.float32
    rel = np.linalg.norm(np.asarray(e16) - e32) / np.linalg.norm(e32)
    assert 1e-4 < rel < 5e-2  # bf16 ran, with bf16's ~3 significant digits
    images = jnp.asarray(rng.uniform(0, 1, (2, 16, 16, 3)), jnp.float32)
    loss, grad = _sds_value_and_grad(g16, images, views)
    assert grad.dtype == jnp.float32 and np.isfinite(float(loss)) and float(jnp.abs(grad).max()) > 0
