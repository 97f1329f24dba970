"""`sculptjax reconstruct` user errors: one line, exit status 2, nothing trained."""

import numpy as np
from PIL import Image

from sculptjax.cli import main


def _write(path, arr):
    Image.fromarray(arr).save(path)
    return str(path)


def test_reconstruct_errors(tmp_path, capsys):
    rgb = np.full((32, 32, 3), 120, np.uint8)
    no_alpha = _write(tmp_path / "rgb.png", rgb)
    assert main(["reconstruct", no_alpha, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "no alpha channel" in err and "--mask" in err and len(err.strip().splitlines()) == 1
    empty = _write(tmp_path / "empty.png", np.dstack([rgb, np.zeros((32, 32), np.uint8)]))
    assert main(["reconstruct", empty, "--out", str(tmp_path / "o")]) == 2
    assert "mask" in capsys.readouterr().err
    alpha = np.zeros((32, 32), np.uint8); alpha[8:24, 8:24] = 255
    good = _write(tmp_path / "good.png", np.dstack([rgb, alpha]))
    (tmp_path / "notzero123" / "unet").mkdir(parents=True)
    assert main(["reconstruct", good, f"guidance.model={tmp_path / 'notzero123'}", "--out", str(tmp_path / "o")]) == 2
    assert "not a diffusers-format Zero-1-to-3 folder" in capsys.readouterr().err
    assert main(["reconstruct", good, "--out", str(tmp_path / "o"), "--set", "reference.distance=2.0"]) == 2
    assert "inside the bound" in capsys.readouterr().err
    assert main(["reconstruct", good, "field.nope=1", "--out", str(tmp_path / "o")]) == 2
    assert "nope" in capsys.readouterr().err
    assert not (tmp_path / "o" / "checkpoints").exists()
