"""ControlNet vs diffusers' ControlNetModel (SDXL-like tiny config, save_pretrained ->
load_controlnet), its residuals fed into the UNet vs diffusers' UNet with additional residuals."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch
from diffusers import ControlNetModel, UNet2DConditionModel

from sculptjax.errors import InputError
from sculptjax.models.load_unet import load_controlnet, load_unet
from test_unet_common import SDXL_SMALL, nchw, nhwc, perturb_, rel_err, sdxl_inputs, torch_added
from tests.models.fast_compile import jit

pytestmark = pytest.mark.heavy  # collected first (tests/conftest.py)


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    torch.manual_seed(0)
    tu = perturb_(UNet2DConditionModel(**SDXL_SMALL))
    tc = perturb_(ControlNetModel.from_unet(tu, conditioning_embedding_out_channels=(8, 16, 16, 32)), seed=1)
    du, dc = tmp_path_factory.mktemp("unet"), tmp_path_factory.mktemp("cn")
    tu.save_pretrained(du)
    tc.save_pretrained(dc)
    return tu, tc, load_unet(du), load_controlnet(dc)


GUESS_MODES = (False, True)


def _cat(*trees):
    return jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *trees)


@pytest.fixture(scope="module")
def outputs(models):
    """Ours and diffusers' (residuals, eps) for both guess modes, and our UNet without residuals.

    One compiled program serves both parametrizations: the ControlNet runs once per guess mode
    (static), then one UNet call takes both modes' residuals stacked on the batch axis, and zero
    residuals (adding zeros is exact: the UNet without residuals) for a third batch slice."""
    tu, tc, (unet, up), (cn, cp) = models
    rng = np.random.default_rng(0)
    x, t, ctx, added = sdxl_inputs(rng, 2, 8, 8, SDXL_SMALL)
    img = rng.uniform(0, 1, (2, 64, 64, 3)).astype(np.float32)
    scale = 0.7

    def f(up, cp, x, t, ctx, added, img, scale):
        res = [cn.apply({"params": cp}, x, t, ctx, img, conditioning_scale=scale, added_cond=added,
                        guess_mode=g) for g in GUESS_MODES]
        n = len(GUESS_MODES) + 1
        zero = jax.tree_util.tree_map(jnp.zeros_like, res[0])
        eps = unet.apply({"params": up}, *_cat(*[(x, t, ctx)] * n), added_cond=_cat(*[added] * n),
                         down_residuals=_cat(*[d for d, _ in res + [zero]]),
                         mid_residual=_cat(*[m for _, m in res + [zero]]))
        *eps, plain = jnp.split(eps, n)
        return res, eps, plain

    res, eps, plain = jit(f)(up, cp, x, t, ctx, added, img, scale)
    out = {}
    for g, (down, mid), e in zip(GUESS_MODES, res, eps):
        with torch.no_grad():
            tdown, tmid = tc(nchw(x), torch.from_numpy(t), torch.from_numpy(ctx), nchw(img), conditioning_scale=scale,
                             added_cond_kwargs=torch_added(added), guess_mode=g, return_dict=False)
            teps = tu(nchw(x), torch.from_numpy(t), torch.from_numpy(ctx), added_cond_kwargs=torch_added(added),
                      down_block_additional_residuals=tdown, mid_block_additional_residual=tmid).sample
        out[g] = (down, mid, e, tdown, tmid, teps)
    return out, plain


@pytest.mark.parametrize("guess_mode", GUESS_MODES)
def test_controlnet_into_unet_matches_diffusers(outputs, guess_mode):
    by_mode, plain = outputs
    down, mid, eps, tdown, tmid, teps = by_mode[guess_mode]
    assert len(down) == len(tdown)
    for a, b in zip(down, tdown):
        assert rel_err(a, nhwc(b)) <= 1e-4
    assert rel_err(mid, nhwc(tmid)) <= 1e-4
    assert rel_err(eps, nhwc(teps)) <= 1e-4
    # the residuals matter: without them the prediction differs
    assert rel_err(plain, eps) > 1e-3


def test_controlnet_bad_condition_size(models, rng):
    _, _, _, (cn, cp) = models
    x, t, ctx, added = sdxl_inputs(rng, 1, 8, 8, SDXL_SMALL)
    with pytest.raises(InputError, match="8x the latent size"):
        # the sizes are checked while tracing: no need to run the encoder
        jax.eval_shape(lambda cp: cn.apply({"params": cp}, x, t, ctx, jnp.zeros((1, 32, 32, 3)), added_cond=added), cp)
