"""Training loop: bit-identical resume from an orbax checkpoint, the NaN guard, bad input."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sculptjax.core.camera import Camera
from sculptjax.errors import ConfigError, InputError, NumericalError
from sculptjax.nerf.config import FieldSchema, PhotometricConfig, ReconstructConfig
from sculptjax.nerf.photometric import check_views
from sculptjax.nerf.train import (GuidedStepCache, Phase, init_train_state, latest_checkpoint, make_optimizer,
                                  phases, prepare_reference, restore_checkpoint, save_checkpoint, train_guided)

TINY_FIELD = FieldSchema(radius=1.0, n_levels=3, log2_hashmap_size=10, base_resolution=4, per_level_scale=2.0,
                         mlp_width=8, mlp_hidden_layers=1)


def tiny_config():
    cfg = ReconstructConfig(steps=4, num_samples=8, field=TINY_FIELD, checkpoint_every=2)
    cfg.reference.resolutions, cfg.reference.milestones = [8], []
    cfg.random_views.resolutions, cfg.random_views.batch_sizes, cfg.random_views.milestones = [6], [1], []
    return cfg


def pull_to_grey(images, views, key, step, nan_from=jnp.inf):
    """An analytic prior: SDS-like pull of the renders toward mid-grey, plus noise from the key;
    NaN from step ``nan_from`` on (a traced value: one compiled step for both uses)."""
    noise = 0.01 * jax.random.normal(key, images.shape)
    return jnp.where(jnp.asarray(step, jnp.float32) >= nan_from, jnp.nan, jnp.mean((images - 0.5 + noise) ** 2))


# The tiny config's compiled step, shared by the resume test and the NaN guard's run.
STEPS = GuidedStepCache()


def _pull_from(nan_from):
    return jax.tree_util.Partial(pull_to_grey, nan_from=jnp.float32(nan_from))


def _image():
    img = np.full((16, 16, 3), 0.2, np.float32)
    m = np.zeros((16, 16), np.float32); m[4:12, 5:11] = 1
    return img, m


def test_default_schedule_is_the_official_one():
    ph = phases(ReconstructConfig())
    assert ph == (Phase(0, 128, 64, 4), Phase(400, 256, 128, 2), Phase(800, 512, 256, 1))
    cfg = ReconstructConfig()
    assert cfg.loss.weights().rgb == 500.0 and cfg.guidance.sds_config().max_step_start == 0.85


def test_resume_is_bit_identical(tmp_path):
    cfg = tiny_config()
    fcfg = cfg.field.field_config()
    opt = make_optimizer(cfg.optim.lr, cfg.optim.beta1, cfg.optim.beta2, cfg.optim.eps)
    step = STEPS.step(cfg, phases(cfg)[0], opt)
    ref = prepare_reference(*_image(), cfg, 8)
    guidance = _pull_from(np.inf)
    w = cfg.loss.weights().as_arrays()
    s = init_train_state(jax.random.PRNGKey(0), fcfg, opt)
    for i in range(4):
        s, terms = step(s, ref, guidance, w)
        if i == 1:
            path = save_checkpoint(tmp_path, s)
    assert latest_checkpoint(tmp_path) == path
    template = init_train_state(jax.random.PRNGKey(7), fcfg, opt)
    r = restore_checkpoint(path, template)
    assert int(r.step) == 2
    for _ in range(2):
        r, _ = step(r, ref, guidance, w)
    for a, b in zip(jax.tree_util.tree_leaves(s), jax.tree_util.tree_leaves(r)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert set(terms) >= {"rgb", "mask", "sds", "orientation", "sparsity", "opaque", "normal_smooth",
                          "normal_smooth_3d", "total"}
    with pytest.raises(InputError, match="does not exist"):
        restore_checkpoint(tmp_path / "nope", template)


def test_nan_guard_names_step_and_term(tmp_path):
    cfg = tiny_config()
    with pytest.raises(NumericalError, match=r"step 1: non-finite loss terms .*sds=nan"):
        train_guided(cfg, *_image(), _pull_from(1), out_dir=tmp_path, progress=False, step_cache=STEPS)
    assert len(STEPS) == 1  # the run reused the resume test's compiled step (or made the one)


def test_bad_input():
    cfg = tiny_config()
    img, m = _image()
    with pytest.raises(InputError, match="mask is empty"):
        train_guided(cfg, img, np.zeros_like(m), pull_to_grey, progress=False)
    cfg.reference.distance = 1.2
    with pytest.raises(ConfigError, match="inside the bound"):
        cfg.validate()
    cams = [Camera.from_spherical(0.0, 0.0, 3.0, 30.0, width=16)]
    with pytest.raises(InputError, match="needs an object mask"):
        check_views(img[None], None, cams, 1.0)
    with pytest.raises(InputError, match="view 0 is empty"):
        check_views(img[None], np.zeros((1, 16, 16)), cams, 1.0)
    inside = [Camera.from_spherical(0.0, 0.0, 0.5, 30.0, width=16)]
    with pytest.raises(InputError, match="inside the scene bound"):
        check_views(img[None], m[None], inside, 1.0)
