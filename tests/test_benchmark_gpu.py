"""``benchmarks/gpu.py --smoke``: every row of the GPU table starts and runs on tiny configs here."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parents[1]


def test_gpu_benchmark_smoke_runs_every_row():
    from benchmarks.gpu import ROWS

    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT)] + sys.path))
    r = subprocess.run([sys.executable, "-m", "benchmarks.gpu", "--smoke", "--budget", "1200"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=1500)
    assert r.returncode == 0, r.stderr[-3000:]
    rows = [json.loads(ln) for ln in r.stderr.splitlines() if ln.startswith("{")]
    assert [x["row"] for x in rows] == list(ROWS)
    failed = {x["row"]: x.get("note") for x in rows if not x["ok"]}
    assert not failed, failed
    assert all(x["s"] > 0 for x in rows)
    table = r.stdout.splitlines()
    assert table[1].startswith("| row |") and len(table) == 3 + len(ROWS)
