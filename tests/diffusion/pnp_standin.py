"""A tiny UNet-like model *function* with the real injection interface, for algorithm tests.

One "resnet" site (its output feeds everything after it) and one self-attention site (q, k), so
that injecting both makes the target streams' output depend on the source stream only.
"""

import jax
import jax.numpy as jnp

from sculptjax.diffusion.schedules import ScheduleConfig
from sculptjax.models.injection import inject_site, pnp_plan

RES = "up_blocks.0.resnets.0"
ATT = "up_blocks.0.attentions.0.transformer_blocks.0.attn1"
PLAN = pnp_plan([RES], [ATT])
SDXL_SCHEDULE = ScheduleConfig(beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear",
                               clip_sample=False, set_alpha_to_one=False, steps_offset=1)
C, D = 4, 8


def init(key):
    ks = jax.random.split(key, 7)
    n = lambda k, s, sc: sc * jax.random.normal(k, s)  # noqa: E731
    return dict(w1=n(ks[0], (C, D), 0.7), wq=n(ks[1], (D, D), 0.5), wk=n(ks[2], (D, D), 0.5),
                wv=n(ks[3], (D, D), 0.5), wo=n(ks[4], (D, C), 0.3), wc=n(ks[5], (3, D), 0.5),
                freq=n(ks[6], (D,), 3.0))


def make_unet_fn(p, calls=None):
    def unet_fn(x, t, cond, *, down_residuals=None, mid_residual=None, injection=None):
        if calls is not None:
            calls.append(x.shape)
        B, h, w, _ = x.shape
        temb = jnp.sin(jnp.asarray(t, jnp.float32) / 1000.0 * p["freq"])
        hid = jnp.tanh(x.reshape(B, h * w, C) @ p["w1"] + temb + cond["text"][:, None, :])
        if down_residuals is not None:
            hid = hid + down_residuals[0].reshape(B, h * w, D)
        if mid_residual is not None:
            hid = hid + mid_residual.reshape(B, 1, D)
        hid, _ = inject_site(injection, RES, hid, "resnets")
        q, _ = inject_site(injection, ATT, hid @ p["wq"], "attentions", ATT + ".to_q")
        k, _ = inject_site(injection, ATT, hid @ p["wk"], "attentions", ATT + ".to_k")
        a = jax.nn.softmax(jnp.einsum("bid,bjd->bij", q, k) / jnp.sqrt(jnp.float32(D)), axis=-1)
        out = (jnp.einsum("bij,bjd->bid", a, hid @ p["wv"]) + hid) @ p["wo"]
        return out.reshape(B, h, w, C)

    return unet_fn


def make_control_fn(p):
    def control_fn(x, t, cond, image, scale):
        B, h, w, _ = x.shape
        feats = jnp.tanh(image.reshape(B, h * w, 3) @ p["wc"])
        s = jnp.asarray(scale, jnp.float32)
        return (s * feats.reshape(B, h, w, D),), s * feats.mean(axis=1)

    return control_fn


def text(key, b=1):
    return {"text": jax.random.normal(key, (b, D))}
