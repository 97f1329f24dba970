"""``benchmarks/gpu.py --smoke``: each kind of row of the GPU table starts and runs on tiny configs
here (the fp32 / bf16 and 1024² / 2048² twins run the same code as the row of each pair taken).
Every kind of row in a fresh process is a slow test (`make test-slow`: each JAX row compiles a
program of tens of seconds); `make test` runs the same entry point in-process on the row that
compiles nothing (torch's UNet). The JAX rows' programs are each tested at tiny sizes in
their own modules (``make_guided_step`` in tests/nerf/test_train.py, ``render`` in
tests/raster/test_render.py, ``make_enhance_fn`` in tests/diffusion/test_enhance.py)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
ROWS = ("unet_ours_bf16", "unet_diffusers_fp32", "raster_1024", "nerf_steps", "enhance_step_1024", "sharded_grid")
FAST_ROWS = ("unet_diffusers_fp32",)


def _check_smoke_output(stdout: str, stderr: str, rows) -> None:
    """One JSON line per row on stderr, in order, each ok with a positive time; the table on stdout."""
    results = [json.loads(ln) for ln in stderr.splitlines() if ln.startswith("{")]
    assert [x["row"] for x in results] == list(rows)
    failed = {x["row"]: x.get("note") for x in results if not x["ok"]}
    assert not failed, failed
    assert all(x["s"] > 0 for x in results)
    table = stdout.splitlines()
    assert table[1].startswith("| row |") and len(table) == 3 + len(rows)
    assert [ln.split("|")[1].strip() for ln in table[3:]] == list(rows)


@pytest.mark.slow
def test_gpu_benchmark_smoke_runs_every_kind_of_row():
    from benchmarks.gpu import ROWS as ALL

    assert set(ROWS) <= set(ALL)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT)] + sys.path))
    r = subprocess.run([sys.executable, "-m", "benchmarks.gpu", "--smoke", "--budget", "3000", "--rows", *ROWS],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=3600)
    assert r.returncode == 0, r.stderr[-3000:]
    _check_smoke_output(r.stdout, r.stderr, ROWS)


def test_gpu_benchmark_smoke_entry_point_on_the_torch_row(capsys):
    from benchmarks.gpu import ROWS as ALL
    from benchmarks.gpu import main

    assert set(FAST_ROWS) <= set(ALL)
    assert main(["--smoke", "--budget", "3000", "--rows", *FAST_ROWS]) == 0
    out = capsys.readouterr()
    _check_smoke_output(out.out, out.err, FAST_ROWS)


@pytest.mark.slow  # its fast twin: tests/pipeline/test_memory_plan.py (the plan against the program run)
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
