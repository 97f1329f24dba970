"""A reconstruct run folder loads back as the extraction Field (the `sculptjax extract` hook)."""

import jax
import jax.numpy as jnp
import numpy as np

from sculptjax.config import config_to_yaml
from sculptjax.extract.sources import load_field
from sculptjax.nerf.config import FieldSchema, ReconstructConfig
from sculptjax.nerf.field import field_apply
from sculptjax.nerf.train import init_train_state, make_optimizer, save_checkpoint


def test_run_folder_loads_as_field(tmp_path):
    cfg = ReconstructConfig(field=FieldSchema(n_levels=3, log2_hashmap_size=10, base_resolution=4,
                                              per_level_scale=2.0, mlp_width=8, mlp_hidden_layers=1))
    (tmp_path / "config.yaml").write_text(config_to_yaml(cfg))
    fcfg = cfg.field.field_config()
    opt = make_optimizer(cfg.optim.lr)
    state = init_train_state(jax.random.PRNGKey(3), fcfg, opt)
    state = state.replace(params=jax.tree_util.tree_map(lambda x: x + 0.01, state.params))
    save_checkpoint(tmp_path / "checkpoints", state)
    field, name = load_field(tmp_path)
    assert "NeRF" in name
    pts = jax.random.uniform(jax.random.PRNGKey(1), (64, 3), minval=-1.5, maxval=1.5)
    d0, a0 = field_apply(state.params, pts, fcfg)
    d1, a1 = field(pts)
    np.testing.assert_array_equal(np.asarray(d0), np.asarray(d1))
    np.testing.assert_array_equal(np.asarray(a0), np.asarray(a1))
    np.testing.assert_allclose(np.asarray(field.bbox), [[-2.0] * 3, [2.0] * 3])
