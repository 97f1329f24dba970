"""Segmentation with SAM at the pipeline level: default prompts, the choice of method, the CLI."""

import json

import numpy as np
import pytest
from PIL import Image

from sculptjax.cli import main
from sculptjax.errors import ConfigError, InputError, MissingWeightsError
from sculptjax.models.sam import embed_image, load_sam, predict_masks
from sculptjax.pipeline.config import MaskConfig
from sculptjax.pipeline.segment import default_prompt, mask_box, object_mask, segment
from tests.models.sam_folder import tiny_sam_folder

H, W = 60, 80


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("sam")
    tiny_sam_folder(d)
    return d


@pytest.fixture(scope="module")
def sam(folder):
    return load_sam(folder)


@pytest.fixture
def no_cache(tmp_path, monkeypatch):
    """An empty local Hugging Face cache: no SAM folder is found."""
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "empty_cache"))


def _photo():
    """A dark disc on a light, clean background."""
    yy, xx = np.mgrid[:H, :W]
    disc = (xx - 50) ** 2 + (yy - 25) ** 2 < 15 ** 2
    img = np.full((H, W, 3), 0.9, np.float32)
    img[disc] = (0.2, 0.3, 0.6)
    return img, disc


def test_default_prompt_is_the_classical_box_else_the_centre():
    img, disc = _photo()
    assert default_prompt(img) == {"box": [36.0, 11.0, 64.0, 39.0]}
    assert mask_box(disc) == (36.0, 11.0, 64.0, 39.0)
    assert default_prompt(np.full((H, W, 3), 0.5, np.float32)) == {"points": [[W / 2, H / 2]], "labels": [1]}


def test_one_point_takes_the_best_of_three_masks_a_box_or_points_the_single_mask(sam):
    img, _ = _photo()
    emb = embed_image(sam, img)
    logits, iou = predict_masks(sam, emb, points=[[50.0, 25.0]])
    best = int(np.argmax(np.asarray(iou)))
    m1, s1 = segment(img, points=[[50.0, 25.0]], sam=sam, embedding=emb)
    assert m1.shape == (H, W) and set(np.unique(m1)) <= {0.0, 1.0}
    assert s1 == pytest.approx(float(iou[best]))
    np.testing.assert_array_equal(m1, np.asarray(logits[best]) > 0)
    box = [36.0, 11.0, 64.0, 39.0]
    for prompt in (dict(box=box), dict(points=[[50.0, 25.0], [5.0, 5.0]], labels=[1, 0]),
                   dict(points=[[50.0, 25.0]], box=box)):
        one, iou1 = predict_masks(sam, emb, multimask=False, **prompt)
        assert one.shape == (1, H, W)
        m, score = segment(img, sam=sam, embedding=emb, **prompt)
        np.testing.assert_array_equal(m, np.asarray(one[0]) > 0)
        assert score == pytest.approx(float(iou1[0]))
    m0, s0 = segment(img, sam=sam)  # no prompt: the classical box, a single mask
    np.testing.assert_array_equal(m0, segment(img, box=box, sam=sam, embedding=emb)[0])
    m3, s3 = segment(img, points=[[50.0, 25.0]], sam=sam)  # the embedding computed here: the same
    np.testing.assert_array_equal(m1, m3)
    assert s1 == s3
    with pytest.raises(InputError, match="embedding"):
        segment(img[:30], points=[[5.0, 5.0]], sam=sam, embedding=emb)


def test_object_mask_chooses_the_method(folder, no_cache):
    img, disc = _photo()
    m, rec = object_mask(MaskConfig(weights=str(folder), point=[50, 25]), img)
    assert rec["method"] == "sam" and rec["prompt"] == {"points": [[50.0, 25.0]], "labels": [1]}
    assert isinstance(rec["iou"], float) and rec["weights"] == str(folder)
    m, rec = object_mask(MaskConfig(), img)  # auto, nothing found: classical
    assert rec == {"method": "classical"} and (m > 0.5).sum() == disc.sum()
    with pytest.raises(MissingWeightsError, match="no SAM folder"):
        object_mask(MaskConfig(method="sam"), img)
    with pytest.raises(MissingWeightsError, match="no SAM folder"):
        object_mask(MaskConfig(box=[1, 2, 30, 40]), img)  # a prompt asks for SAM
    with pytest.raises(ConfigError, match="mask.point"):
        object_mask(MaskConfig(weights=str(folder), point=[1, 2, 3]), img)
    with pytest.raises(ConfigError, match="mask.method"):
        object_mask(MaskConfig(method="grabcut"), img)
    # a prompt outside the photo is that, with or without SAM weights, in the config's own words
    for cfg in (MaskConfig(point=[W + 5, 10]), MaskConfig(weights=str(folder), box=[50, 10, 20, 40]),
                MaskConfig(point=[float("nan"), 3])):
        with pytest.raises(InputError, match=r"mask\.(point|box) \[") as info:
            object_mask(cfg, img)
        assert "np." not in str(info.value) and "SAM folder" not in str(info.value)
    with pytest.raises(InputError, match="--mask") as info:  # classical, nothing found: sculpt's advice
        object_mask(MaskConfig(), np.full((H, W, 3), 0.5, np.float32))


def test_segment_command(folder, tmp_path, no_cache, capsys):
    img, disc = _photo()
    path = tmp_path / "photo.png"
    Image.fromarray((img * 255).astype(np.uint8)).save(path)
    out = tmp_path / "out"
    assert main(["segment", str(path), "--weights", str(folder), "--point", "50,25", "--out", str(out)]) == 0
    mask = np.asarray(Image.open(out / "mask.png"))
    assert mask.shape == (H, W) and set(np.unique(mask)) <= {0, 255}
    assert np.asarray(Image.open(out / "overlay.png")).shape[:2] == (H, W)
    rec = json.loads((out / "segment.json").read_text())
    assert rec["method"] == "sam" and rec["prompt"]["points"] == [[50.0, 25.0]] and isinstance(rec["iou"], float)
    assert "SAM" in capsys.readouterr().out
    # nothing found: the classical method, and it says so
    assert main(["segment", str(path), "--out", str(tmp_path / "c")]) == 0
    assert "classical" in capsys.readouterr().out
    rec = json.loads((tmp_path / "c" / "segment.json").read_text())
    assert rec["method"] == "classical" and rec["iou"] is None
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "c" / "mask.png")) > 0, disc)
    # user errors: one line, exit 2
    for bad in (["--box", "1,2,3"], ["--box", "50,10,20,40", "--weights", str(folder)],
                ["--point", f"{W + 5},10", "--weights", str(folder)]):
        assert main(["segment", str(path), "--out", str(tmp_path / "e")] + bad) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("sculptjax segment: error:") and "\n" not in err


def test_segment_command_precision(folder, tmp_path, no_cache):
    """--precision loads SAM in it and segment.json records it; auto is fp32 on the CPU."""
    img, _ = _photo()
    path = tmp_path / "photo.png"
    Image.fromarray((img * 255).astype(np.uint8)).save(path)
    recs = {}
    for p in ("auto", "bf16"):
        assert main(["segment", str(path), "--weights", str(folder), "--point", "50,25", "--precision", p,
                     "--out", str(tmp_path / p)]) == 0
        recs[p] = json.loads((tmp_path / p / "segment.json").read_text())
    assert recs["auto"]["precision"] == "fp32" and recs["bf16"]["precision"] == "bf16"
    assert recs["bf16"]["iou"] != recs["auto"]["iou"]  # the encoder really ran in bf16
    assert abs(recs["bf16"]["iou"] - recs["auto"]["iou"]) < 0.05 * max(1.0, abs(recs["auto"]["iou"]))
    assert main(["segment", str(path), "--out", str(tmp_path / "c"), "--precision", "bf16"]) == 0
    assert json.loads((tmp_path / "c" / "segment.json").read_text())["precision"] is None  # no network ran


def test_sculpt_mask_stage_records_the_method(folder, tmp_path, no_cache):
    from sculptjax.pipeline.sculpt import load_pipeline_config, sculpt
    from sculptjax.pipeline.stages import read_stage_log

    img, _ = _photo()
    path, edit = tmp_path / "photo.png", tmp_path / "edit.yaml"
    Image.fromarray((img * 255).astype(np.uint8)).save(path)
    edit.write_text("edits: [{op: rotate, degrees: 42}]\n")  # applied never: the run stops after the mask
    for overrides, want in (([f"mask.weights={folder}", "mask.point=[50,25]"], "sam"), ([], "classical")):
        run = tmp_path / want
        cfg = load_pipeline_config(None, ["stop_after=mask"] + overrides)
        res = sculpt(path, class_name="disc", edit=edit, cfg=cfg, run_dir=run)
        assert res.stages["mask"].summary["method"] == want
        assert any(line.startswith("ran mask") and line.endswith(f"method={want}") for line in read_stage_log(run))
