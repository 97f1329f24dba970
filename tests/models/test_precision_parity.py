"""bf16 / fp16 parity with the reference libraries, network by network.

For each network a tiny random diffusers / transformers model is saved (``save_pretrained``; the
UNet and SAM also with ``variant="fp16"``, whose fp16 file their fp16 run loads) and loaded
through our loader in bf16 and in fp16. Both implementations run the same inputs with the same
rounded weights; each is compared with the torch model in float64 (``.double()``) on the same
inputs.
The error is the relative L2 error ||y - y64|| / ||y64||, the largest over a network's outputs;
ours must be at most ``RATIO`` times torch's own (``.to(torch.bfloat16)`` / ``.half()`` on the
CPU, which runs every op of these networks in both dtypes).

``python tests/models/test_precision_parity.py`` prints the table of docs/precision.md.
"""

import copy
import functools
import sys
import tempfile
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
import torch

if __name__ == "__main__":  # run as a script: the repository root first on the path
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tests.diffusion import tiny_sdxl as TS  # noqa: E402
from tests.models.fast_compile import jit  # noqa: E402
from tests.models.sam_folder import tiny_sam_folder  # noqa: E402

RATIO = 1.5
DTYPES = {"bf16": (jnp.bfloat16, torch.bfloat16), "fp16": (jnp.float16, torch.float16)}


def rel_l2(y, ref) -> float:
    """||y - ref||_2 / ||ref||_2 in float64."""
    y, ref = np.asarray(y, np.float64).ravel(), np.asarray(ref, np.float64).ravel()
    return float(np.linalg.norm(y - ref) / np.linalg.norm(ref))


def _np(t):
    return t.detach().double().numpy()


def _nhwc(t):
    return _np(t).transpose(0, 2, 3, 1)


def _nchw(a, dt):
    return torch.from_numpy(np.ascontiguousarray(np.asarray(a).transpose(0, 3, 1, 2))).to(dt)


def _t(a, dt):
    return torch.from_numpy(np.asarray(a)).to(dt)


def _randomise(model, seed, std):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn(p.shape, generator=g) * std)
    return model.eval()


# ------------------------------------------------------------------------------- the networks
# Each case: (torch model in float32, folder, inputs (numpy float32), torch_run(model, inputs, dt)
# -> {name: array}, ours(dtype_name) -> {name: array}); torch_run sees inputs cast to dt.

@functools.lru_cache(maxsize=None)
def unet_case():
    m, _, _ = TS.tiny_unet()
    d = tempfile.mkdtemp(prefix="parity_unet_")
    m.save_pretrained(d)
    copy.deepcopy(m).half().save_pretrained(d, variant="fp16")
    rng = np.random.default_rng(0)
    inputs = dict(x=rng.standard_normal((2, 8, 8, 4)), ctx=rng.standard_normal((2, TS.L, TS.D)),
                  text_embeds=rng.standard_normal((2, TS.P)), time_ids=rng.random((2, 6)) * 64)
    inputs = {k: v.astype(np.float32) for k, v in inputs.items()}

    def torch_run(model, a, dt):
        added = {"text_embeds": _t(a["text_embeds"], dt), "time_ids": _t(a["time_ids"], dt)}
        return {"eps": _nhwc(model(_nchw(a["x"], dt), 641, _t(a["ctx"], dt), added_cond_kwargs=added).sample)}

    def ours(name):
        from sculptjax.models.load_unet import load_unet

        module, params = load_unet(d, name, variant="fp16" if name == "fp16" else None)
        fn = jit(lambda p, a: module.apply({"params": p}, a["x"], 641.0, a["ctx"], added_cond={
            "text_embeds": a["text_embeds"], "time_ids": a["time_ids"]}))
        return {"eps": fn(params, inputs)}, params

    return m, inputs, torch_run, ours


@functools.lru_cache(maxsize=None)
def controlnet_case():
    cn, d, _ = TS.tiny_controlnet()
    rng = np.random.default_rng(1)
    inputs = dict(x=rng.standard_normal((2, 8, 8, 4)), ctx=rng.standard_normal((2, TS.L, TS.D)),
                  image=rng.random((2, 64, 64, 3)), text_embeds=rng.standard_normal((2, TS.P)),
                  time_ids=rng.random((2, 6)) * 64)
    inputs = {k: v.astype(np.float32) for k, v in inputs.items()}

    def torch_run(model, a, dt):
        added = {"text_embeds": _t(a["text_embeds"], dt), "time_ids": _t(a["time_ids"], dt)}
        down, mid = model(_nchw(a["x"], dt), 641, _t(a["ctx"], dt), _nchw(a["image"], dt), conditioning_scale=0.7,
                          added_cond_kwargs=added, return_dict=False)
        return {"residuals": np.concatenate([_nhwc(r).ravel() for r in list(down) + [mid]])}

    def ours(name):
        from sculptjax.models.load_unet import load_controlnet

        module, params = load_controlnet(d, name)

        def run(p, a):
            down, mid = module.apply({"params": p}, a["x"], 641.0, a["ctx"], a["image"], conditioning_scale=0.7,
                                     added_cond={"text_embeds": a["text_embeds"], "time_ids": a["time_ids"]})
            return jnp.concatenate([r.astype(jnp.float32).ravel() for r in list(down) + [mid]])

        return {"residuals": jit(run)(params, inputs)}, params

    return cn, inputs, torch_run, ours


@functools.lru_cache(maxsize=None)
def vae_folder():
    from diffusers import AutoencoderKL

    torch.manual_seed(0)
    v = AutoencoderKL(in_channels=3, out_channels=3, down_block_types=("DownEncoderBlock2D",) * 3,
                      up_block_types=("UpDecoderBlock2D",) * 3, block_out_channels=(16, 32, 32), layers_per_block=1,
                      latent_channels=4, norm_num_groups=8, sample_size=32)
    v = _randomise(v, 3, 0.02)
    d = tempfile.mkdtemp(prefix="parity_vae_")
    v.save_pretrained(d)
    return v, d


def _vae_case(part):
    from sculptjax.models.vae import load_vae, vae_decode, vae_encode

    v, d = vae_folder()
    rng = np.random.default_rng(2)
    if part == "encode":
        inputs = {"x": np.clip(rng.standard_normal((1, 32, 32, 3)) * 0.5, -1, 1).astype(np.float32)}
    else:
        inputs = {"z": rng.standard_normal((1, 8, 8, 4)).astype(np.float32)}

    def torch_run(model, a, dt):
        if part == "encode":
            return {"mean": _nhwc(model.encode(_nchw(a["x"], dt)).latent_dist.mean)}
        return {"image": _nhwc(model.decode(_nchw(a["z"], dt)).sample)}

    def ours(name):
        module, params = load_vae(d, name)
        if part == "encode":
            return {"mean": jit(lambda p, a: vae_encode(module, p, a["x"]).mean)(params, inputs)}, params
        return {"image": jit(lambda p, a: vae_decode(module, p, a["z"]))(params, inputs)}, params

    return v, inputs, torch_run, ours


vae_encode_case = functools.lru_cache(maxsize=None)(lambda: _vae_case("encode"))
vae_decode_case = functools.lru_cache(maxsize=None)(lambda: _vae_case("decode"))


def _clip_case(projection: bool):
    from transformers import CLIPTextConfig, CLIPTextModel, CLIPTextModelWithProjection

    from sculptjax.models.clip_text import clip_text_forward, load_text_encoder

    cfg = CLIPTextConfig(vocab_size=300, hidden_size=32, intermediate_size=64, num_hidden_layers=3,
                         num_attention_heads=4, max_position_embeddings=16, projection_dim=24, bos_token_id=298,
                         eos_token_id=299, pad_token_id=1, hidden_act="gelu" if projection else "quick_gelu")
    torch.manual_seed(4)
    m = _randomise((CLIPTextModelWithProjection if projection else CLIPTextModel)(cfg), 5, 0.02)
    d = tempfile.mkdtemp(prefix="parity_clip_")
    m.save_pretrained(d)
    rng = np.random.default_rng(3)
    ids = rng.integers(3, 290, (2, 16))
    ids[:, 0], ids[0, 9], ids[1, 15] = 298, 299, 299
    ids[0, 10:] = 299  # SDXL's second tokenizer pads with the end token
    inputs = {"ids": ids.astype(np.int32)}

    def torch_run(model, a, dt):
        out = model(torch.from_numpy(a["ids"]).long(), output_hidden_states=True)
        pooled = out.text_embeds if projection else out.pooler_output
        return {"penultimate": _np(out.hidden_states[-2]), "last": _np(out.last_hidden_state), "pooled": _np(pooled)}

    def ours(name):
        module, params = load_text_encoder(d, name)

        def run(p, a):
            out = clip_text_forward(module, p, a["ids"])
            pooled = out.text_embeds if projection else out.pooler_output
            return {"penultimate": out.hidden_states[-2], "last": out.last_hidden_state, "pooled": pooled}

        return jit(run)(params, inputs), params

    return m, inputs, torch_run, ours


clip_l_case = functools.lru_cache(maxsize=None)(lambda: _clip_case(False))
clip_bigg_case = functools.lru_cache(maxsize=None)(lambda: _clip_case(True))


@functools.lru_cache(maxsize=None)
def sam_case():
    from sculptjax.models.sam import SamModel, load_sam
    from sculptjax.precision import to_float32

    d = tempfile.mkdtemp(prefix="parity_sam_")
    ref, _ = tiny_sam_folder(d)
    copy.deepcopy(ref).half().save_pretrained(d, variant="fp16")
    rng = np.random.default_rng(4)
    inputs = {"pixels": rng.standard_normal((1, 64, 64, 3)).astype(np.float32),
              "points": np.array([[[20.0, 41.0], [50.0, 12.0]]], np.float32), "labels": np.array([[1, 0]], np.int32)}

    def torch_run(model, a, dt):
        out = model(pixel_values=_nchw(a["pixels"], dt), input_points=_t(a["points"][None], dt),
                    input_labels=torch.from_numpy(a["labels"][None]).long(), multimask_output=True)
        return {"masks": _np(out.pred_masks[0]), "iou": _np(out.iou_scores[0])}

    def ours(name):
        sam = load_sam(d, dtype=name, variant="fp16" if name == "fp16" else None)
        dt = DTYPES[name][0]

        def run(p, a):  # as embed_image and predict_masks run it
            emb = sam.module.apply({"params": p}, a["pixels"].astype(dt), method=SamModel.image_embeddings)
            low, iou = sam.module.apply({"params": to_float32(p)}, to_float32(emb[0]), a["points"], a["labels"],
                                        method=SamModel.decode)
            return {"masks": low, "iou": iou}

        return jit(run)(sam.params, inputs), sam.params

    return ref, inputs, torch_run, ours


CASES = {"unet": unet_case, "controlnet": controlnet_case, "vae_encode": vae_encode_case,
         "vae_decode": vae_decode_case, "clip_l": clip_l_case, "clip_bigG": clip_bigg_case, "sam": sam_case}


def parity_errors(case: str, dtype: str):
    """(our error, torch's error, our params) of network ``case`` in ``dtype`` ('bf16' | 'fp16'),
    each the largest relative L2 error over the network's outputs against torch in float64."""
    model, inputs, torch_run, ours = CASES[case]()
    tdt = DTYPES[dtype][1]
    with torch.no_grad():
        ref = torch_run(copy.deepcopy(model).double(), inputs, torch.float64)
        low = torch_run(copy.deepcopy(model).to(tdt), inputs, tdt)
    out, params = ours(dtype)
    theirs = max(rel_l2(low[k], ref[k]) for k in ref)
    mine = max(rel_l2(np.asarray(out[k], np.float64), ref[k]) for k in ref)
    return mine, theirs, params


@pytest.mark.parametrize("dtype", list(DTYPES))
@pytest.mark.parametrize("case", list(CASES))
def test_reduced_precision_error_at_most_the_references(case, dtype):
    mine, theirs, params = parity_errors(case, dtype)
    floating = [a for a in __import__("jax").tree_util.tree_leaves(params) if jnp.issubdtype(a.dtype, jnp.floating)]
    assert {a.dtype for a in floating} == {jnp.dtype(DTYPES[dtype][0])}  # loaded into the requested dtype
    assert 0 < theirs < 0.1  # the reference really ran in reduced precision
    assert mine <= RATIO * theirs, f"{case} {dtype}: ours {mine:.3e} vs torch {theirs:.3e}"


def main():
    print("| network | dtype | ours | torch | ours / torch |")
    print("|---|---|---|---|---|")
    for case in CASES:
        for dtype in DTYPES:
            mine, theirs, _ = parity_errors(case, dtype)
            print(f"| {case} | {dtype} | {mine:.2e} | {theirs:.2e} | {mine / theirs:.2f} |", flush=True)


if __name__ == "__main__":
    main()
