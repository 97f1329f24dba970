"""Photometric mode on an analytic scene: a sphere whose colour depends on the hit point, rendered
by exact ray-sphere intersection (independent of the volume renderer).

The fit of 240 steps, whose bounds are the converged figures (`make test-slow`), has a twin of 80
steps in `make test`: the same training and evaluation, its bounds those of a fit a third of the
way (a field that did not train, or trained wrong, fails both)."""

import numpy as np
import pytest

from sculptjax.core.camera import Camera
from sculptjax.nerf.config import FieldSchema, PhotometricConfig
from sculptjax.nerf.photometric import psnr, render_eval, train_photometric
from sculptjax.nerf.volume_render import camera_rays

pytestmark = pytest.mark.heavy  # collected first (tests/conftest.py)

R = 0.5


def _sphere_views(cams):
    imgs, masks = [], []
    for c in cams:
        o, d = (np.asarray(a, np.float64) for a in camera_rays(c))
        b = (o * d).sum(-1)
        disc = b ** 2 - ((o * o).sum(-1) - R ** 2)
        hit = disc > 0
        t = -b - np.sqrt(np.maximum(disc, 0))
        p = o + t[:, None] * d
        col = np.clip(0.5 + 0.45 * np.sign(p) * (np.abs(p) / R) ** 0.5, 0, 1)   # octant colours
        img = np.where(hit[:, None], col, 1.0)
        imgs.append(img.reshape(c.height, c.width, 3))
        masks.append(hit.reshape(c.height, c.width).astype(np.float32))
    return np.stack(imgs).astype(np.float32), np.stack(masks)


# steps: (training loss falls below this share of the first step's, training-view PSNR, held-out
# PSNR, silhouette error, centre depth error); measured at 240 steps:
# ~29.5 dB, ~22.5 dB, ~0.03, and at 80 steps under both XLA pipelines: 0.60, 18.0 dB, 16.5 dB,
# 0.069, 0.23
BOUNDS = {240: (0.2, 26.0, 19.0, 0.1, 0.15), 80: (0.75, 16.5, 15.0, 0.1, 0.3)}


@pytest.mark.parametrize("steps", [pytest.param(240, marks=pytest.mark.slow), 80])
def test_fits_analytic_sphere(steps):
    loss_share, train_psnr, held_psnr, silhouette, depth = BOUNDS[steps]
    cams = [Camera.from_spherical(e, a, 2.5, 35.0, width=20) for e, a in
            [(0, 0), (0, 90), (0, 180), (0, -90), (60, 45), (-30, -135), (30, 200), (45, -20)]]
    imgs, masks = _sphere_views(cams)
    cfg = PhotometricConfig(steps=steps, rays_per_step=512, num_samples=24, num_importance=8, scan_chunk=40,
                            occupancy_resolution=16, occupancy_every=40,
                            field=FieldSchema(radius=1.0, n_levels=4, log2_hashmap_size=12, base_resolution=8,
                                              per_level_scale=1.6, mlp_width=16, mlp_hidden_layers=1,
                                              blob_scale=5.0, blob_std=0.5))
    state, grid, hist = train_photometric(cfg, imgs[:7], masks[:7], cams[:7], progress=False)
    assert hist[-1]["step"] == steps and hist[-1]["rgb"] < loss_share * hist[0]["rgb"]
    ev = render_eval(state.params, cfg, cams[6:], grid)
    assert psnr(ev["rgb"][0], imgs[6]) > train_psnr   # a training view
    got = psnr(ev["rgb"][1], imgs[7])
    assert got > held_psnr, got                        # the held-out view
    # silhouette: binary GT coverage vs opacity, off only along the boundary
    assert float(np.mean(np.abs(np.asarray(ev["opacity"][1]) - masks[7]))) < silhouette
    # depth of the centre pixel: distance to the sphere's front along the axis
    c = cams[7]
    z = float(ev["depth"][1][c.height // 2, c.width // 2])
    assert abs(z - (2.5 - R)) < depth, z
