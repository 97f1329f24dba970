"""The NeRF hook of ``sculptjax extract``: a reconstruct run folder (or one of its checkpoints)
-> ``sculptjax.extract.Field``.

A run folder is what ``sculptjax reconstruct --out DIR`` writes: ``DIR/config.yaml`` (the
ReconstructConfig) and orbax checkpoints ``DIR/checkpoints/step_XXXXXXX``. Giving DIR loads the
latest checkpoint; giving a ``step_*`` folder loads that one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Tuple

import numpy as np

from sculptjax.errors import InputError

__all__ = ["FIELD_LOADER", "is_nerf_run", "load_nerf_field"]


def _run_and_checkpoint(path: Path) -> Tuple[Path, Path | None]:
    p = Path(path)
    if p.name.startswith("step_") and p.parent.name == "checkpoints":
        return p.parent.parent, p
    from sculptjax.nerf.train import latest_checkpoint

    return p, latest_checkpoint(p / "checkpoints")


def is_nerf_run(path) -> bool:
    run, ckpt = _run_and_checkpoint(Path(path))
    return (run / "config.yaml").is_file() and ckpt is not None and ckpt.is_dir()


def load_nerf_field(path, options=None):
    """The trained field of a reconstruct run: Field(make_field_fn(cfg), params, cube bbox)."""
    import jax

    from sculptjax.config import load_config
    from sculptjax.extract.field import Field
    from sculptjax.nerf.config import ReconstructConfig
    from sculptjax.nerf.field import make_field_fn
    from sculptjax.nerf.train import init_train_state, make_optimizer, restore_checkpoint

    run, ckpt = _run_and_checkpoint(Path(path))
    if ckpt is None or not (run / "config.yaml").is_file():
        raise InputError(f"{path} is not a reconstruct run: need config.yaml and checkpoints/step_*")
    cfg = load_config(ReconstructConfig, run / "config.yaml")
    fcfg = cfg.field.field_config()
    opt = make_optimizer(cfg.optim.lr, cfg.optim.beta1, cfg.optim.beta2, cfg.optim.eps)
    template = init_train_state(jax.random.PRNGKey(0), fcfg, opt)
    state = restore_checkpoint(ckpt, template)
    r = fcfg.radius
    return Field(make_field_fn(fcfg), state.params, np.array([[-r] * 3, [r] * 3], np.float32))


FIELD_LOADER = ("NeRF reconstruct run (sculptjax.nerf)", is_nerf_run, load_nerf_field)
