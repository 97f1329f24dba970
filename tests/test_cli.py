import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from sculptjax.cli import main


def _exit_status(argv):
    """main(argv)'s exit status, whether it returns it or argparse exits with it."""
    try:
        return main(argv)
    except SystemExit as e:
        return e.code


def test_help_and_version(capsys):
    # in-process: the real `python -m sculptjax` entry point runs in test_user_error_is_one_line_exit_2
    assert _exit_status(["--version"]) == 0
    assert "sculptjax 0.1.0" in capsys.readouterr().out
    assert _exit_status(["--help"]) == 0
    out = capsys.readouterr().out
    assert "demo" in out and "info" in out


def test_user_error_is_one_line_exit_2():
    proc = subprocess.run([sys.executable, "-m", "sculptjax", "demo", "--size", "3", "--out", "/tmp/x"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "--size" in proc.stderr


def test_info_runs(capsys):
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert "jax" in out and "devices" in out and "dino" in out


def test_demo_writes_asset_and_manifest(tmp_path):
    assert main(["demo", "--out", str(tmp_path), "--size", "64", "--quick", "--stages"]) == 0
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    for key in ("asset_glb", "skeleton", "background"):
        assert Path(manifest["files"][key]).exists()
    assert not (tmp_path / "render").exists()  # ``--stages`` with no names runs none
    from sculptjax.io import load_mesh
    m = load_mesh(manifest["files"]["asset_glb"])
    assert m.has_texture and m.num_faces > 5000
    sk = json.loads((tmp_path / "asset" / "skeleton.json").read_text())
    assert len(sk["names"]) >= 8
    assert np.asarray(sk["rest_transforms"]).shape == (len(sk["names"]), 4, 4)


def test_unknown_demo_stage_is_one_line_exit_2(tmp_path, capsys):
    # in-process, through the entry point's own function (the process itself: the test above)
    capsys.readouterr()
    assert _exit_status(["demo", "--out", str(tmp_path / "out"), "--stages", "rendr"]) == 2
    err = capsys.readouterr().err
    assert "rendr" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()
