"""Random-initialised networks for the benchmarks: the real configs need no weights to be timed.

Parameters are drawn leaf by leaf on the default device (scaled normals, ones for norm scales) from
the shapes of ``eval_shape`` — no ``module.init`` graph is compiled. Needs only JAX and sculptjax's
models (no diffusers), so it runs on the GPU image as well.
"""

from __future__ import annotations

from pathlib import Path

SCHEDULER = dict(beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear", clip_sample=False,
                 set_alpha_to_one=False, steps_offset=1, timestep_spacing="leading", _class_name="DDIMScheduler")
"""The SDXL base DDIM scheduler config (the parts the schedules read)."""

SDXL_BASE = dict(
    act_fn="silu", addition_embed_type="text_time", addition_time_embed_dim=256, attention_head_dim=[5, 10, 20],
    block_out_channels=[320, 640, 1280], cross_attention_dim=2048,
    down_block_types=["DownBlock2D", "CrossAttnDownBlock2D", "CrossAttnDownBlock2D"], flip_sin_to_cos=True,
    freq_shift=0, in_channels=4, layers_per_block=2, mid_block_type="UNetMidBlock2DCrossAttn", norm_eps=1e-5,
    norm_num_groups=32, out_channels=4, projection_class_embeddings_input_dim=2816, sample_size=128,
    transformer_layers_per_block=[1, 2, 10], up_block_types=["CrossAttnUpBlock2D", "CrossAttnUpBlock2D", "UpBlock2D"],
    use_linear_projection=True)
"""stabilityai/stable-diffusion-xl-base-1.0 unet/config.json (computation-relevant keys)."""

SDXL_CONTROLNET = dict(SDXL_BASE, conditioning_embedding_out_channels=[16, 32, 96, 256])
"""diffusers/controlnet-depth-sdxl-1.0 config.json (computation-relevant keys)."""

TINY = dict(sample_size=16, in_channels=4, out_channels=4, block_out_channels=[32, 64], layers_per_block=1,
            down_block_types=["DownBlock2D", "CrossAttnDownBlock2D"],
            up_block_types=["CrossAttnUpBlock2D", "UpBlock2D"], cross_attention_dim=32, attention_head_dim=[2, 4],
            transformer_layers_per_block=[1, 1], norm_num_groups=8, addition_embed_type="text_time",
            addition_time_embed_dim=8, projection_class_embeddings_input_dim=80, use_linear_projection=True)
TINY_CONTROLNET = dict(TINY, conditioning_embedding_out_channels=[8, 16, 16, 32])
"""A tiny SDXL-like UNet and its ControlNet (one layer per block)."""


def random_params(template, seed: int = 0, dtype=None):
    """A parameter tree of ``template``'s shapes: normals / sqrt(fan_in) tiled from one host pool,
    norm scales 1; placed on the default device, then cast to ``dtype`` in one compiled call."""
    import jax
    import numpy as np

    pool = np.random.default_rng(seed).standard_normal(1 << 22, dtype=np.float32)
    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    out, off = [], 0
    for path, leaf in leaves:
        if str(getattr(path[-1], "key", path[-1])) == "scale":
            out.append(np.ones(leaf.shape, np.float32))
            continue
        n = int(np.prod(leaf.shape))
        fan_in = int(np.prod(leaf.shape[:-1])) if len(leaf.shape) > 1 else int(leaf.shape[0])
        arr = np.resize(pool[off: off + n], n)  # repeats the pool's tail when the leaf is larger
        out.append((arr * np.float32(fan_in ** -0.5)).reshape(leaf.shape))
        off = (off + 7919) % (pool.size // 2)
    params = jax.device_put(jax.tree_util.tree_unflatten(treedef, out))
    if dtype is None or np.dtype(dtype) == np.float32:  # already float32: no cast program to compile
        return params
    return jax.jit(lambda t: jax.tree_util.tree_map(lambda a: a.astype(dtype), t))(params)


def random_unet(config: dict, dtype=None, seed: int = 0):
    """A ``Component`` of a UNet built from a diffusers config with random parameters."""
    import jax
    import jax.numpy as jnp

    from sculptjax.models.load_unet import unet_from_config
    from sculptjax.models.pipeline import Component

    dtype = dtype or jnp.float32
    module = unet_from_config(config, dtype=dtype)
    x, t, c, a = module.example_inputs((1, 8, 8))
    template = jax.eval_shape(lambda: module.init(jax.random.PRNGKey(0), x, t, c, added_cond=a))["params"]
    return Component(module, random_params(template, seed, dtype))


def random_controlnet(config: dict, dtype=None, seed: int = 1):
    """A ``Component`` of a ControlNet built from a diffusers config with random parameters."""
    import jax
    import jax.numpy as jnp

    from sculptjax.models.controlnet import ControlNet
    from sculptjax.models.pipeline import Component
    from sculptjax.models.unet_config import UNetConfig

    dtype = dtype or jnp.float32
    module = ControlNet(UNetConfig.from_dict(config, controlnet=True), dtype=dtype)
    args, kwargs = module.example_inputs((1, 8, 8))
    template = jax.eval_shape(lambda: module.init(jax.random.PRNGKey(0), *args, **kwargs))["params"]
    return Component(module, random_params(template, seed, dtype))


def random_base(unet):
    """A base ``Pipeline`` holding only ``unet`` and the SDXL scheduler config (no VAE, no text encoders)."""
    from sculptjax.models.pipeline import Pipeline

    return Pipeline(unet, None, None, None, None, None, None, dict(SCHEDULER), {}, Path("random-init"))


def random_program_inputs(unet_cfg: dict, latent: int, seed: int = 0):
    """(z0, bg_latent, control_image, mask, conds) of the enhancement program at ``latent``² latents:
    random latents, a centred square mask, random SDXL conditioning with 77 tokens."""
    import jax
    import jax.numpy as jnp

    from sculptjax.diffusion.enhance import EnhanceConds

    k = jax.random.split(jax.random.PRNGKey(seed), 8)
    size = latent * 8
    d_text = unet_cfg["projection_class_embeddings_input_dim"] - 6 * unet_cfg["addition_time_embed_dim"]

    def cond(key):
        a, b = jax.random.split(key)
        return {"encoder_hidden_states": jax.random.normal(a, (1, 77, unet_cfg["cross_attention_dim"])),
                "text_embeds": jax.random.normal(b, (1, d_text)),
                "time_ids": jnp.asarray([[size, size, 0, 0, size, size]], jnp.float32)}

    z0 = jax.random.normal(k[0], (latent, latent, 4))
    bg = jax.random.normal(k[1], (latent, latent, 4))
    image = jax.random.uniform(k[2], (1, size, size, 3))
    mask = jnp.zeros((size, size), jnp.float32).at[size // 4: 3 * size // 4, size // 4: 3 * size // 4].set(1.0)
    return z0, bg, image, mask, EnhanceConds(cond(k[3]), cond(k[4]), cond(k[5]))
