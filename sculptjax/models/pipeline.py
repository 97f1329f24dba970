"""Whole diffusers pipeline folders, and SDXL's prompt/conditioning preparation.

``load_pipeline(path_or_repo_id)`` reads ``model_index.json`` and loads each component it names
that sculptjax has a network for (unet, vae, text_encoder, text_encoder_2, tokenizer, tokenizer_2,
controlnet) with the component loaders; the scheduler config is kept as its JSON dict (build a
schedule from it with ``sculptjax.diffusion.ScheduleConfig.from_dict``). Components named
``[null, null]`` (the SDXL refiner has no first text encoder) are None. An inpainting UNet
(``in_channels = 9``, e.g. diffusers/stable-diffusion-xl-1.0-inpainting-0.1) loads like any other;
``Pipeline.is_inpainting`` says so and ``sculptjax.diffusion.sdxl_inpaint`` runs it.

SDXL conditioning (Podell et al. 2023, sec. 2.1-2.2), as diffusers' StableDiffusionXLPipeline:

    prompt_embeds  (B, S, D1 + D2) = concat(h_{L-1}(CLIP-L), h_{L-1}(bigG))   ("penultimate", clip_skip=None)
    pooled         (B, P)          = text_embeds of text_encoder_2 (projection of the EOS token)
    time_ids       (B, 6)          = (orig_h, orig_w, crop_top, crop_left, target_h, target_w)
    negative       zeros when no negative prompt and ``force_zeros_for_empty_prompt``, else the
                   same encoding of the negative prompt (default "")
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, NamedTuple, Optional, Sequence, Tuple, Union

import jax
import jax.numpy as jnp

from sculptjax.errors import ConfigError, InputError, MissingWeightsError
from sculptjax.io.config_json import read_config_json
from sculptjax.precision import to_float32

__all__ = ["Component", "Pipeline", "load_pipeline", "SDXLPromptEmbeds", "encode_prompt_sdxl", "encode_prompt",
           "sdxl_time_ids", "sdxl_refiner_time_ids", "sdxl_conditioning", "unet_eps_fn"]

_KNOWN = ("unet", "vae", "text_encoder", "text_encoder_2", "tokenizer", "tokenizer_2", "controlnet")


class Component(NamedTuple):
    """A network and its parameters: ``module.apply({'params': params}, ...)``."""

    module: Any
    params: Any


class Pipeline(NamedTuple):
    """A loaded diffusers pipeline folder. Absent components are None."""

    unet: Component
    vae: Optional[Component]
    text_encoder: Optional[Component]
    text_encoder_2: Optional[Component]
    tokenizer: Any
    tokenizer_2: Any
    controlnet: Optional[Component]
    scheduler_config: Optional[Dict[str, Any]]
    model_index: Dict[str, Any]
    folder: Path

    @property
    def force_zeros_for_empty_prompt(self) -> bool:
        return bool(self.model_index.get("force_zeros_for_empty_prompt", False))

    @property
    def is_inpainting(self) -> bool:
        """Whether the UNet is an inpainting UNet: 9 input channels (4 latent + 1 mask + 4 masked image)."""
        return self.unet.module.config.in_channels == 9


def _present(index: Dict[str, Any], name: str, folder: Path) -> bool:
    entry = index.get(name)
    if isinstance(entry, (list, tuple)):
        return entry[0] is not None and entry[1] is not None
    return name == "controlnet" and (folder / name / "config.json").is_file()


def load_pipeline(path_or_repo_id, dtype=jnp.float32, *, variant: Optional[str] = None,
                  allow_pickle: bool = False) -> Pipeline:
    """Load a diffusers pipeline folder (or a repo id from the local HF cache, offline).

    Every present component is loaded in ``dtype`` (a dtype or a ``sculptjax.precision`` name)
    through its loader (``load_unet``, ``load_vae``, ``load_text_encoder``, ``load_tokenizer``,
    ``load_controlnet``), but the VAE under float16 when its config says ``force_upcast`` (the
    SDXL VAE overflows fp16): float32 then, as diffusers upcasts it. ``variant='fp16'`` reads the
    ``*.fp16.safetensors`` files. Errors name the file or key.
    """
    from sculptjax.io.weights import resolve_model_dir
    from sculptjax.models.clip_text import load_text_encoder
    from sculptjax.models.load_unet import load_controlnet, load_unet
    from sculptjax.models.tokenizer import load_tokenizer
    from sculptjax.models.vae import load_vae, read_vae_config
    from sculptjax.precision import param_dtype_of

    folder = resolve_model_dir(str(path_or_repo_id))
    mi = folder / "model_index.json"
    if not mi.is_file():
        raise MissingWeightsError(f"{folder} has no model_index.json: not a diffusers pipeline folder (load "
                                  "single components with load_unet / load_vae / load_text_encoder)")
    index = read_config_json(mi, "pipeline index")
    if not _present(index, "unet", folder):
        raise ConfigError(f"{mi} names no unet; sculptjax pipelines need one")
    dtype = param_dtype_of(dtype)
    kw = dict(variant=variant, allow_pickle=allow_pickle)
    sub = lambda n: folder / n  # noqa: E731

    def comp(name, loader, dt=dtype):
        if not _present(index, name, folder):
            return None
        if not sub(name).is_dir():
            raise MissingWeightsError(f"{mi} names component {name!r} but {sub(name)} does not exist")
        return Component(*loader(sub(name), dt, **kw))

    unet = comp("unet", load_unet)
    vae_upcast = (dtype == jnp.float16 and _present(index, "vae", folder) and (sub("vae") / "config.json").is_file()
                  and read_vae_config(sub("vae")).force_upcast)
    vae = comp("vae", load_vae, jnp.float32 if vae_upcast else dtype)
    te = comp("text_encoder", load_text_encoder)
    te2 = comp("text_encoder_2", load_text_encoder)
    tok = load_tokenizer(sub("tokenizer")) if _present(index, "tokenizer", folder) else None
    tok2 = load_tokenizer(sub("tokenizer_2")) if _present(index, "tokenizer_2", folder) else None
    cn = comp("controlnet", load_controlnet)
    sched = None
    sc = folder / "scheduler" / "scheduler_config.json"
    if sc.is_file():
        sched = read_config_json(sc, "scheduler config")
    return Pipeline(unet, vae, te, te2, tok, tok2, cn, sched, index, folder)


class SDXLPromptEmbeds(NamedTuple):
    """prompt_embeds / negative_prompt_embeds (B, S, D1+D2); pooled / negative_pooled (B, P)."""

    prompt_embeds: jax.Array
    negative_prompt_embeds: Optional[jax.Array]
    pooled_prompt_embeds: jax.Array
    negative_pooled_prompt_embeds: Optional[jax.Array]


def _as_list(p: Union[str, Sequence[str]]) -> list:
    return [p] if isinstance(p, str) else list(p)


def _encode_pairs(pairs, prompts_per_pair, max_length, hidden_index):
    """Run every (tokenizer, encoder) on its prompts: -> (concat of chosen hidden states, pooled)."""
    from sculptjax.models.clip_text import clip_text_forward

    embeds, pooled = [], None
    for (tok, enc), prompts in zip(pairs, prompts_per_pair):
        ids = tok(prompts, max_length=max_length if max_length is not None else tok.max_length)
        out = clip_text_forward(enc.module, enc.params, jnp.asarray(ids, jnp.int32))
        if pooled is None and out.text_embeds is not None:
            pooled = out.text_embeds
        embeds.append(out.hidden_states[hidden_index])
    return jnp.concatenate(embeds, axis=-1), pooled


def encode_prompt_sdxl(pipe: Pipeline, prompt: Union[str, Sequence[str]], negative_prompt=None, *,
                       prompt_2=None, negative_prompt_2=None, do_classifier_free_guidance: bool = True,
                       clip_skip: Optional[int] = None) -> SDXLPromptEmbeds:
    """SDXL text conditioning of B prompts (diffusers' ``StableDiffusionXLPipeline.encode_prompt``).

    Uses both text encoders when present (the refiner has only text_encoder_2). Prompts longer
    than the tokenizer limit are truncated with a warning. ``clip_skip`` k picks h_{L-1-k}.
    """
    pairs = [(t, e) for t, e in ((pipe.tokenizer, pipe.text_encoder), (pipe.tokenizer_2, pipe.text_encoder_2))
             if t is not None and e is not None]
    if not pairs:
        raise ConfigError(f"{pipe.folder}: the pipeline has no (tokenizer, text encoder) pair")
    prompts = _as_list(prompt)
    prompts_2 = _as_list(prompt_2) if prompt_2 is not None else prompts
    if len(prompts_2) != len(prompts):
        raise InputError(f"prompt_2 has {len(prompts_2)} entries, prompt has {len(prompts)}")
    per_pair = [prompts, prompts_2][:len(pairs)]  # diffusers zips [prompt, prompt_2] with the pairs present
    hidx = -2 if clip_skip is None else -(clip_skip + 2)
    pe, pooled = _encode_pairs(pairs, per_pair, None, hidx)
    if pooled is None:
        raise ConfigError(f"{pipe.folder}: no text encoder with a projection (CLIPTextModelWithProjection); "
                          "SDXL needs its pooled text_embeds")
    neg = neg_pooled = None
    if do_classifier_free_guidance:
        if negative_prompt is None and pipe.force_zeros_for_empty_prompt:
            neg, neg_pooled = jnp.zeros_like(pe), jnp.zeros_like(pooled)
        else:
            n1 = negative_prompt if negative_prompt is not None else ""
            n2 = negative_prompt_2 if negative_prompt_2 is not None else n1
            n1 = len(prompts) * [n1] if isinstance(n1, str) else list(n1)
            n2 = len(prompts) * [n2] if isinstance(n2, str) else list(n2)
            if len(n1) != len(prompts) or len(n2) != len(prompts):
                raise InputError(f"negative_prompt has {len(n1)} entries, prompt has {len(prompts)}")
            per_neg = [n1, n2][:len(pairs)]
            neg, neg_pooled = _encode_pairs(pairs, per_neg, pe.shape[1], -2)  # diffusers: always penultimate
    return SDXLPromptEmbeds(pe, neg, pooled, neg_pooled)


def encode_prompt(tokenizer, text_encoder: Component, prompt: Union[str, Sequence[str]]) -> jax.Array:
    """SD 1.x/2.x / Zero-1-to-3 style text conditioning: last_hidden_state (B, S, D)."""
    from sculptjax.models.clip_text import clip_text_forward

    ids = tokenizer(_as_list(prompt))
    return clip_text_forward(text_encoder.module, text_encoder.params, jnp.asarray(ids, jnp.int32)).last_hidden_state


def sdxl_time_ids(original_size: Tuple[int, int], crop_top_left: Tuple[int, int] = (0, 0),
                  target_size: Optional[Tuple[int, int]] = None) -> jax.Array:
    """SDXL base micro-conditioning (6,) float32: original (h, w), crop (top, left), target (h, w)."""
    target = original_size if target_size is None else target_size
    return jnp.asarray(tuple(original_size) + tuple(crop_top_left) + tuple(target), jnp.float32)


def sdxl_refiner_time_ids(original_size: Tuple[int, int], crop_top_left: Tuple[int, int] = (0, 0),
                          aesthetic_score: float = 6.0) -> jax.Array:
    """SDXL refiner micro-conditioning (5,) float32: original (h, w), crop (top, left), aesthetic score
    (diffusers' ``requires_aesthetics_score``; negatives use 2.5 by default)."""
    return jnp.asarray(tuple(original_size) + tuple(crop_top_left) + (aesthetic_score,), jnp.float32)


def sdxl_conditioning(embeds: SDXLPromptEmbeds, time_ids: jax.Array,
                      negative_time_ids: Optional[jax.Array] = None) -> Tuple[dict, Optional[dict]]:
    """(cond, uncond) pytrees for ``unet_eps_fn`` / the sampling loops, each with leading batch B:
    {'encoder_hidden_states': (B, S, D), 'text_embeds': (B, P), 'time_ids': (B, n)}."""
    b = embeds.prompt_embeds.shape[0]
    tid = jnp.broadcast_to(time_ids, (b,) + time_ids.shape[-1:])
    cond = {"encoder_hidden_states": embeds.prompt_embeds, "text_embeds": embeds.pooled_prompt_embeds,
            "time_ids": tid}
    if embeds.negative_prompt_embeds is None:
        return cond, None
    ntid = tid if negative_time_ids is None else jnp.broadcast_to(negative_time_ids, tid.shape)
    uncond = {"encoder_hidden_states": embeds.negative_prompt_embeds,
              "text_embeds": embeds.negative_pooled_prompt_embeds, "time_ids": ntid}
    return cond, uncond


def unet_eps_fn(unet: Component):
    """eps_fn(x, t, cond) for the sampling loops: x (B, H, W, C), t () timestep, cond as
    ``sdxl_conditioning`` makes (``text_embeds``/``time_ids`` only for text_time UNets). The UNet
    runs in its module's dtype; eps comes back in float32 for the sampler's float32 arithmetic."""
    module, params = unet

    def eps_fn(x, t, cond):
        added = None
        if "text_embeds" in cond:
            added = {"text_embeds": cond["text_embeds"], "time_ids": cond["time_ids"]}
        return to_float32(module.apply({"params": params}, x, t, cond["encoder_hidden_states"], added_cond=added))

    return eps_fn
