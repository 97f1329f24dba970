"""``sculptjax plan``: the table and the JSON of a plan whose architectures come from model folders
that hold only a ``config.json`` (no weights), and its one-line errors."""

import json

import pytest

from sculptjax.cli import main


@pytest.fixture(scope="module")
def config_folders(tmp_path_factory):
    """Tiny DINO / CLIP / MiDaS folders holding only config.json, and the torch models' sizes."""
    from transformers import CLIPVisionConfig, CLIPVisionModelWithProjection, DPTConfig, ViTConfig

    tiny = dict(hidden_size=32, num_hidden_layers=2, num_attention_heads=4, intermediate_size=37, image_size=32,
                patch_size=8)
    root = tmp_path_factory.mktemp("configs")
    clip_cfg = CLIPVisionConfig(**tiny, projection_dim=16)
    for name, cfg in (("dino", ViTConfig(**tiny)), ("clip", clip_cfg),
                      ("midas", DPTConfig(**dict(tiny, num_hidden_layers=4), backbone_out_indices=[0, 1, 2, 3],
                                          neck_hidden_sizes=[8, 16, 24, 32], fusion_hidden_size=16))):
        (root / name).mkdir()
        cfg.to_json_file(str(root / name / "config.json"))
    clip_params = sum(p.numel() for p in CLIPVisionModelWithProjection(clip_cfg).parameters())
    return root, clip_params


def test_plan_of_the_metrics_from_config_only_folders(config_folders, tmp_path, capsys):
    root, clip_params = config_folders
    out = tmp_path / "plan.json"
    rc = main(["plan", "--stages", "metrics", "--precision", "bf16", "--json", str(out),
               f"evaluate.dino={root / 'dino'}", f"evaluate.clip={root / 'clip'}", f"evaluate.midas={root / 'midas'}"])
    assert rc == 0
    printed = capsys.readouterr()
    assert "metrics/clip" in printed.out and "peak" in printed.out and "planning metrics" in printed.err
    plans = json.loads(out.read_text())["stages"]
    assert [p["stage"] for p in plans] == ["metrics/dino", "metrics/clip", "metrics/midas"]
    for p in plans:
        assert {"stage", "precision", "params_bytes", "temp_bytes", "peak_bytes"} <= set(p)
        assert p["precision"] == "fp32"  # the metrics networks plan (and run) in float32
        assert p["peak_bytes"] >= p["argument_bytes"] + p["output_bytes"] + p["temp_bytes"] - p["alias_bytes"]
        assert p["peak_bytes"] >= p["params_bytes"] and p["temp_bytes"] > 0
    # the architecture is the folder's: the CLIP tower's parameters are the torch model's, in float32
    assert plans[1]["params_bytes"] == 4 * clip_params


@pytest.mark.parametrize("argv, words", [
    (["plan", "--size", "100", "--stages", "metrics"], "multiple of 64"),
    (["plan", "--precision", "fp8"], "invalid choice"),
    (["plan", "--stages", "nerf"], "invalid choice"),
])
def test_plan_errors_are_one_line(argv, words, capsys):
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse's own usage errors
        rc = e.code
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1
