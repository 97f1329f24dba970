"""SAM parity with transformers' SamModel + SamProcessor through save_pretrained -> load_sam."""

import json

import jax.numpy as jnp
import numpy as np
import pytest
import torch
from safetensors.torch import save_file
from scipy import ndimage

from sculptjax.errors import InputError, MissingWeightsError, WeightsError
from sculptjax.models.sam import SamModel, embed_image, load_sam, postprocess_masks, predict_masks
from sculptjax.models.sam.processing import scale_coordinates
from tests.metrics.helpers import rel_err
from tests.models.fast_compile import jit
from tests.models.sam_folder import tiny_sam_folder

H, W = 120, 100  # the photo: shrunk to 64 x 53 and padded to 64 x 64 for the tiny model


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """(torch SamModel, SamProcessor, folder, our Sam, photo uint8 (H, W, 3))."""
    folder = tmp_path_factory.mktemp("sam")
    ref, proc = tiny_sam_folder(folder)
    rng = np.random.default_rng(0)
    img = ndimage.gaussian_filter(rng.uniform(0, 255, (H, W, 3)), (3, 3, 0))
    img = np.clip((img - img.mean()) * 6 + 128, 0, 255).astype(np.uint8)
    return ref, proc, folder, load_sam(folder), img


PROMPTS = {
    "point": dict(points=[[30.0, 70.0]], labels=[1]),
    "box": dict(box=[10.0, 20.0, 80.0, 100.0]),
    "point+box": dict(points=[[30.0, 70.0], [70.0, 30.0]], labels=[1, 0], box=[10.0, 20.0, 80.0, 100.0]),
    "point+mask": dict(points=[[30.0, 70.0]], labels=[1],
                       mask=np.random.default_rng(1).standard_normal((32, 32)).astype(np.float32)),
}


def _torch_inputs(proc, img, prompt):
    kw = {}
    if "points" in prompt:
        kw.update(input_points=[[prompt["points"]]], input_labels=[[prompt["labels"]]])
    if "box" in prompt:
        kw.update(input_boxes=[[prompt["box"]]])
    inputs = proc(images=img, return_tensors="pt", **kw)
    if "mask" in prompt:
        inputs["input_masks"] = torch.from_numpy(prompt["mask"])[None, None]
    return inputs


@pytest.fixture(scope="module")
def embedding(tiny):
    """(the processor's pixel values, our image embedding of them): the pixels depend on the photo
    only, so every prompt's test decodes this one embedding."""
    _, proc, _, sam, img = tiny
    pixel_values = proc(images=img, return_tensors="pt")["pixel_values"]
    x = jnp.asarray(pixel_values.numpy().transpose(0, 2, 3, 1))
    embed = jit(lambda p, x: sam.module.apply({"params": p}, x, method=SamModel.image_embeddings))
    return pixel_values, embed(sam.params, x)


def test_image_embeddings_match_transformers(tiny, embedding):
    ref, _, _, _, _ = tiny
    pixel_values, ours = embedding
    with torch.no_grad():
        want = ref.get_image_embeddings(pixel_values).numpy().transpose(0, 2, 3, 1)
    assert rel_err(np.asarray(ours), want) < 1e-4


@pytest.mark.parametrize("name", list(PROMPTS))
def test_masks_and_iou_match_transformers(tiny, embedding, name):
    ref, proc, _, sam, img = tiny
    prompt = PROMPTS[name]
    inputs = _torch_inputs(proc, img, prompt)
    with torch.no_grad():
        out = ref(**inputs, multimask_output=True)
    want_low, want_iou = out.pred_masks.numpy()[0], out.iou_scores.numpy()[0]
    # our coordinate scaling gives the processor's
    resized = tuple(inputs["reshaped_input_sizes"][0].tolist())
    pts = box = lab = None
    if "points" in prompt:
        pts = scale_coordinates(prompt["points"], (H, W), resized)
        np.testing.assert_allclose(pts, inputs["input_points"][0, 0].numpy(), rtol=1e-6)
        pts, lab = jnp.asarray(pts)[None], jnp.asarray(prompt["labels"], jnp.int32)[None]
    if "box" in prompt:
        box = scale_coordinates(prompt["box"], (H, W), resized)
        np.testing.assert_allclose(box, inputs["input_boxes"][0, 0].numpy(), rtol=1e-6)
        box = jnp.asarray(box)[None]
    mask = jnp.asarray(prompt["mask"])[None] if "mask" in prompt else None
    pixel_values, emb = embedding
    np.testing.assert_array_equal(inputs["pixel_values"].numpy(), pixel_values.numpy())  # the same photo
    emb = emb[0]
    low, iou = sam.module.apply({"params": sam.params}, emb, pts, lab, box, mask, method=SamModel.decode)
    assert low.shape == want_low.shape == (1, 3, 32, 32)
    assert rel_err(np.asarray(low), want_low) < 1e-4
    assert rel_err(np.asarray(iou), want_iou) < 1e-4
    # post-processing: the same low-res logits give the processor's full-size masks
    full = np.asarray(postprocess_masks(jnp.asarray(want_low[0]), (H, W), resized, sam.processor)) > 0
    want_full = proc.post_process_masks(out.pred_masks, inputs["original_sizes"], inputs["reshaped_input_sizes"])
    want_full = want_full[0][0].numpy()
    assert full.shape == want_full.shape == (3, H, W)
    assert (full == want_full).mean() >= 0.999


@pytest.mark.parametrize("name", ["box", "point+box"])
def test_single_mask_output_matches_transformers(tiny, embedding, name):
    """multimask=False (SAM's output for a box or several points) against multimask_output=False."""
    ref, proc, _, sam, img = tiny
    prompt = PROMPTS[name]
    inputs = _torch_inputs(proc, img, prompt)
    with torch.no_grad():
        out = ref(**inputs, multimask_output=False)
    want_low, want_iou = out.pred_masks.numpy()[0], out.iou_scores.numpy()[0]
    pts = lab = None
    if "points" in prompt:
        pts = jnp.asarray(inputs["input_points"][0, 0].numpy())[None]
        lab = jnp.asarray(prompt["labels"], jnp.int32)[None]
    box = jnp.asarray(inputs["input_boxes"][0, 0].numpy())[None]
    low, iou = sam.module.apply({"params": sam.params}, embedding[1][0], pts, lab, box, None, False,
                                method=SamModel.decode)
    assert low.shape == want_low.shape == (1, 1, 32, 32) and iou.shape == want_iou.shape == (1, 1)
    assert rel_err(np.asarray(low), want_low) < 1e-4
    assert rel_err(np.asarray(iou), want_iou) < 1e-4


def test_predict_end_to_end_matches_transformers(tiny):
    """Photo -> embed_image -> predict_masks against SamProcessor + SamModel + post_process_masks.

    The processors differ only by the uint8 rounding of the resized photo (PIL resizes in uint8).
    """
    ref, proc, _, sam, img = tiny
    prompt = PROMPTS["point+box"]
    inputs = _torch_inputs(proc, img, prompt)
    with torch.no_grad():
        out = ref(**inputs, multimask_output=True)
    want = proc.post_process_masks(out.pred_masks, inputs["original_sizes"], inputs["reshaped_input_sizes"])[0][0]
    emb = embed_image(sam, img.astype(np.float32) / 255)
    logits, iou = predict_masks(sam, emb, **prompt)
    assert logits.shape == (3, H, W)
    assert (np.asarray(logits) > 0).mean() > 0.01  # not trivially empty
    assert (np.asarray(logits > 0) == want.numpy()).mean() >= 0.99
    np.testing.assert_allclose(np.asarray(iou), out.iou_scores.numpy()[0, 0], rtol=0.05, atol=0.05)


def test_prompt_errors(tiny):
    sam, img = tiny[3], tiny[4]
    emb = embed_image(sam, img.astype(np.float32) / 255)
    with pytest.raises(InputError, match="outside"):
        predict_masks(sam, emb, points=[[W + 3.0, 10.0]])
    with pytest.raises(InputError, match="x1 < x0"):
        predict_masks(sam, emb, box=[50.0, 10.0, 20.0, 60.0])
    with pytest.raises(InputError, match="prompt"):
        predict_masks(sam, emb)
    with pytest.raises(InputError, match="mask_input"):
        predict_masks(sam, emb, points=[[5.0, 5.0]], mask_input=np.zeros((16, 16), np.float32))


def test_loader_errors(tiny, tmp_path):
    ref, _, folder, _, _ = tiny
    with pytest.raises(MissingWeightsError, match="no config.json"):
        load_sam(tmp_path)
    # a missing key is named
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.json").write_text((folder / "config.json").read_text())
    sd = {k: v.clone() for k, v in ref.state_dict().items() if "rel_pos_h" not in k or ".layers.1." not in k}
    save_file(sd, str(bad / "model.safetensors"))
    with pytest.raises(WeightsError, match=r"missing.*vision_encoder\.layers\.1\.attn\.rel_pos_h"):
        load_sam(bad)
    # another model type
    cfg = json.loads((folder / "config.json").read_text())
    (bad / "config.json").write_text(json.dumps({**cfg, "model_type": "vit"}))
    with pytest.raises(WeightsError, match="'vit' model"):
        load_sam(bad)


def test_loader_accepts_the_tied_prompt_table(tiny, tmp_path):
    """A file may also hold the tied copy prompt_encoder.shared_embedding.* (as the in-memory state dict does)."""
    ref, _, folder, sam, _ = tiny
    sd = {k: v.clone() for k, v in ref.state_dict().items()}
    assert "prompt_encoder.shared_embedding.positional_embedding" in sd
    (tmp_path / "config.json").write_text((folder / "config.json").read_text())
    save_file(sd, str(tmp_path / "model.safetensors"))
    other = load_sam(tmp_path)
    np.testing.assert_array_equal(np.asarray(other.params["shared_image_embedding"]["positional_embedding"]),
                                  np.asarray(sam.params["shared_image_embedding"]["positional_embedding"]))
    # without a processor config the defaults are scaled to the model's input size
    assert other.processor.longest_edge == 64 and other.processor.pad_size == (64, 64)
