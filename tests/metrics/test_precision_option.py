"""The metrics networks' precision: fp32 by default, bf16 on request, scores near the fp32 ones."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sculptjax.metrics import evaluate
from sculptjax.metrics.handles import resolve


@pytest.mark.parametrize("kind", ["dino", "clip", "midas"])
def test_default_fp32_and_bf16_on_request(tiny_folders, kind):
    path = tiny_folders[0][kind]
    dtypes = {a.dtype for a in jax.tree_util.tree_leaves(resolve(path, kind).params)}
    assert dtypes == {jnp.dtype(jnp.float32)}
    low = {a.dtype for a in jax.tree_util.tree_leaves(resolve(path, kind, precision="bf16").params)}
    assert low == {jnp.dtype(jnp.bfloat16)}


def test_bf16_scores_near_fp32(tiny_folders, rng):
    paths, _ = tiny_folders
    imgs = [rng.integers(0, 256, (48, 48, 3), dtype=np.uint8) for _ in range(3)]
    ex = [(imgs[0], imgs[1], imgs[2]), (imgs[1], imgs[0], imgs[0])]
    kw = dict(dino=paths["dino"], clip=paths["clip"], midas=paths["midas"], batch_size=2)
    full, low = evaluate(ex, **kw), evaluate(ex, precision="bf16", **kw)
    for f, b in zip(full, low):
        for k in ("dino", "clip_i"):  # cosines in [-1, 1]: bf16 embeddings move them by ~1e-2
            assert isinstance(b[k], float) and abs(b[k] - f[k]) < 5e-2
        assert abs(b["d_rmse"] - f["d_rmse"]) <= 0.1 * max(f["d_rmse"], 1e-3) + 1e-3
    assert any(b["dino"] != f["dino"] for f, b in zip(full, low))  # bf16 really ran
