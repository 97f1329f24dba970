"""experiments/inverse_sculpting.py end to end at a tiny size, in a fresh process (it turns
jax_enable_x64 on for its process): every pose start is scouted, the lowest loss goes on, and the
figure, table and record are written. The gradients it follows are checked against finite
differences in tests/deform/test_edit_fn.py (its fast twin in `make test`)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).parents[2]


@pytest.mark.slow
def test_inverse_sculpting_scouts_every_start_and_goes_on_with_the_best(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT)] + sys.path))
    r = subprocess.run([sys.executable, "experiments/inverse_sculpting.py", "--steps", "6", "--size", "32",
                        "--faces", "600", "--pose-starts=-15,15,45", "--scout-steps", "2", "--out", str(tmp_path)],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr[-3000:]
    rec = json.loads((tmp_path / "inverse_sculpting.json").read_text())
    scouted = dict((a, loss) for a, loss in rec["scouted"])
    assert sorted(scouted) == [-15.0, 15.0, 45.0]
    assert rec["start"][0] == min(scouted, key=scouted.get)  # the lowest scouting loss went on
    assert len(rec["loss"]) == 6 and np.isfinite(rec["loss"]).all()
    assert np.allclose(rec["true"], [35.0, 0.0, 0.12, -0.05, 18.0])
    assert (tmp_path / "inverse_sculpting.png").stat().st_size > 0
    assert "| pose left_shoulder" in (tmp_path / "inverse_sculpting.md").read_text()
