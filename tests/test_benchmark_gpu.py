"""``benchmarks/gpu.py --smoke``: each kind of row of the GPU table starts and runs on tiny configs
here (the fp32 / bf16 and 1024² / 2048² twins run the same code as the row of each pair taken)."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parents[1]
ROWS = ("unet_ours_bf16", "unet_diffusers_fp32", "raster_1024", "nerf_steps", "enhance_step_1024", "sharded_grid")


def test_gpu_benchmark_smoke_runs_every_kind_of_row():
    from benchmarks.gpu import ROWS as ALL

    assert set(ROWS) <= set(ALL)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT)] + sys.path))
    r = subprocess.run([sys.executable, "-m", "benchmarks.gpu", "--smoke", "--budget", "3000", "--rows", *ROWS],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=3600)
    assert r.returncode == 0, r.stderr[-3000:]
    rows = [json.loads(ln) for ln in r.stderr.splitlines() if ln.startswith("{")]
    assert [x["row"] for x in rows] == list(ROWS)
    failed = {x["row"]: x.get("note") for x in rows if not x["ok"]}
    assert not failed, failed
    assert all(x["s"] > 0 for x in rows)
    table = r.stdout.splitlines()
    assert table[1].startswith("| row |") and len(table) == 3 + len(ROWS)


def test_gpu_benchmark_plan_row_runs_the_planned_programs():
    """The enhance plan row on tiny configs: the enhancement runs on host-resident weights and the
    row carries the plan's peak (the CPU reports no device peak, so no ratio)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT)] + sys.path))
    r = subprocess.run([sys.executable, "-m", "benchmarks.gpu", "--smoke", "--budget", "3000", "--rows",
                        "enhance_plan_1024"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=3600)
    assert r.returncode == 0, r.stderr[-3000:]
    (row,) = [json.loads(ln) for ln in r.stderr.splitlines() if ln.startswith("{")]
    assert row["ok"], row.get("note")
    assert row["plan_mib"] > 0 and "enhance/base" in row["what"] and row["s"] > 0
    assert (row["peak_mib"] is None) == (row["ratio"] is None)
