"""Texture bake: renders of the baked mesh match the field's albedo; seams padded; refinement."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image
from scipy import ndimage

from sculptjax.core import Camera
from sculptjax.errors import InputError
from sculptjax.extract import (BakeOptions, IsosurfaceOptions, PackOptions, bake_texture, dilate_texture,
                               extract_isosurface, refine_texture, render_field_albedo, render_textured,
                               sphere_field, torus_field, uv_atlas, uv_rasterize)
from tests.extract.helpers import point_to_mesh

pytestmark = pytest.mark.heavy  # collected first (tests/conftest.py)

SIZE = 512


def _views(n=8, width=256):
    az = jnp.arange(n, dtype=jnp.float32) * (360.0 / n)
    el = jnp.where(jnp.arange(n) % 2 == 0, 20.0, -15.0).astype(jnp.float32)
    return jax.vmap(lambda e, a: Camera.from_spherical(e, a, 3.8, 20.0, width=width))(el, az)


def _atlas(name):
    # band-limited but busy albedo (8 rad/unit) so that seams and filtering errors would show
    field = (sphere_field(radius=0.6, albedo_freq=8.0) if name == "sphere"
             else torus_field(0.55, 0.22, albedo_freq=8.0))
    iso = extract_isosurface(field, IsosurfaceOptions(resolution=64, face_budget=6000))
    return name, field, uv_atlas(iso.mesh, pack=PackOptions(resolution=SIZE, padding=4))


# the torus's worst pixel (a maximum over 8 views) is within 10 % of its bound, and the cheap
# pipeline's rounding moves it past it: that case runs in `make test-slow`, under the default
# pipeline; the sphere runs the same bake and checks in `make test`
@pytest.fixture(scope="module", params=["sphere", pytest.param("torus", marks=pytest.mark.slow)])
def atlas(request):
    return _atlas(request.param)


@pytest.fixture(scope="module")
def sphere_atlas():
    return _atlas("sphere")


def _compare(mesh, field, cams):
    rgb, mask = render_textured(mesh, cams)
    ref, rmask = render_field_albedo(mesh, field, cams)
    m = np.asarray(mask & rmask)
    err = np.abs(np.asarray(rgb) - np.asarray(ref)).max(-1)[m]
    mse = ((np.asarray(rgb) - np.asarray(ref)) ** 2)[m].mean()
    return 10 * np.log10(1.0 / mse), err.max(), np.asarray(rgb), m


def test_bake_psnr_over_8_views_and_no_seams(atlas, tmp_path):
    name, field, mesh = atlas
    baked = bake_texture(mesh, field, BakeOptions(texture_size=SIZE, gutter=8))
    cams = _views()
    psnr, worst, rgb, m = _compare(baked, field, cams)
    assert m.mean() > 0.1
    assert psnr >= 35.0, (name, psnr)
    assert worst < 0.06, (name, worst)  # a seam line would show as a few badly wrong pixels
    # close-up artefact: the centre of view 0, 4x nearest upscaled
    crop = rgb[0, 64:192, 64:192]
    Image.fromarray((np.clip(crop, 0, 1) * 255).astype(np.uint8)).resize((512, 512), Image.NEAREST).save(
        tmp_path / f"bake_closeup_{name}.png")


def test_without_gutter_seams_appear(sphere_atlas):
    name, field, mesh = sphere_atlas
    baked = bake_texture(mesh, field, BakeOptions(texture_size=SIZE, gutter=0))
    _, worst, _, _ = _compare(baked, field, _views())
    assert worst > 0.1  # bilinear lookups at chart borders read unfilled texels


def test_uv_rasterized_texels_lie_on_the_surface(sphere_atlas):
    name, field, mesh = sphere_atlas
    world, cov, tri = (np.asarray(a) for a in uv_rasterize(mesh, SIZE))
    assert 0.2 < cov.mean() < 1.0
    np.testing.assert_array_equal(cov, tri >= 0)
    d = point_to_mesh(world[cov], np.asarray(mesh.vertices), np.asarray(mesh.faces))
    assert d.max() < 1e-4
    # each covered texel centre lies inside its face's UV triangle
    r, c = np.nonzero(cov)
    p = np.stack([(c + 0.5) / SIZE, 1.0 - (r + 0.5) / SIZE], -1)
    t = np.asarray(mesh.uvs)[np.asarray(mesh.uv_faces)[tri[cov]]].astype(np.float64)
    cross = lambda a, b: a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    s = np.stack([cross(t[:, (k + 1) % 3] - t[:, k], p - t[:, k]) for k in range(3)], 1)
    inside = np.all(s >= -1e-7, 1) | np.all(s <= 1e-7, 1)
    assert inside.mean() > 0.999


def test_dilation_grows_by_rings_and_keeps_covered_texels(rng):
    mask = np.zeros((40, 50), bool)
    mask[10:20, 12:30] = True
    mask[30, 40] = True
    tex = rng.random((40, 50, 3)).astype(np.float32)
    out, grown = dilate_texture(jnp.asarray(tex), jnp.asarray(mask), 3)
    out, grown = np.asarray(out), np.asarray(grown)
    np.testing.assert_array_equal(out[mask], tex[mask])
    cheb = ndimage.distance_transform_cdt(~mask, metric="chessboard")
    np.testing.assert_array_equal(grown, cheb <= 3)
    # a first-ring texel is the mean of its covered neighbours
    np.testing.assert_allclose(out[9, 11], tex[10, 12], rtol=1e-6)
    np.testing.assert_allclose(out[9, 15], tex[10, 14:17].mean(0), rtol=1e-5)
    # beyond the rings: the mean covered colour
    np.testing.assert_allclose(out[0, 49], tex[mask].mean(0), rtol=1e-5)


def test_refinement_reduces_the_render_loss(key):
    field = sphere_field(radius=0.6, albedo_freq=4.0)
    iso = extract_isosurface(field, IsosurfaceOptions(resolution=24, face_budget=800))
    mesh = uv_atlas(iso.mesh, pack=PackOptions(resolution=64))
    grey = mesh.replace(texture=jnp.full((64, 64, 3), 0.5, jnp.float32))
    out, losses = refine_texture(grey, field, key, BakeOptions(refine_steps=12, refine_views=1,
                                                              refine_resolution=64, refine_lr=0.1))
    losses = np.asarray(losses)
    assert losses.shape == (12,) and np.all(np.isfinite(losses))
    assert losses[-1] < 0.3 * losses[0]
    assert float(jnp.abs(out.texture - grey.texture).max()) > 0.05


def test_bake_input_errors(sphere_atlas, key):
    name, field, mesh = sphere_atlas
    with pytest.raises(InputError):
        bake_texture(mesh.replace(uvs=None, uv_faces=None), field)
    with pytest.raises(InputError):
        bake_texture(mesh, field, BakeOptions(texture_size=32, refine_steps=2))  # no key
