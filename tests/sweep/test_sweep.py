import csv
import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from sculptjax.errors import ConfigError, InputError
from sculptjax.io import save_image
from sculptjax.sweep import expand_runs, load_case_manifest, load_sweep, run_sweep, table1

FAKE = "tests.sweep.fake_runs:metric_run"
REPO = Path(__file__).resolve().parents[2]


def _make_cases(tmp_path, names=("a_pose", "b_rotation", "c_fail")):
    cats = ["pose", "rotation", "carving"]
    cases = []
    for k, n in enumerate(names):
        save_image(tmp_path / f"{n}.png", np.full((8, 8, 3), k / 3, np.float32))
        (tmp_path / f"{n}.yaml").write_text("edits: []\n")
        cases.append({"name": n, "image": f"{n}.png", "class": "thing", "edit": f"{n}.yaml", "category": cats[k]})
    (tmp_path / "cases.yaml").write_text(yaml.safe_dump({"cases": cases}))
    return tmp_path / "cases.yaml"


def _make_sweep(tmp_path, **extra):
    _make_cases(tmp_path)
    d = {"name": "t", "cases": "cases.yaml", "grid": {"enhance.tau_f": [0.2, 0.4]},
         "runs": [{"method": "coarse", "overrides": ["enhance.method=coarse"]}], "run_root": str(tmp_path / "runs")}
    d.update(extra)
    (tmp_path / "sweep.yaml").write_text(yaml.safe_dump(d))
    return tmp_path / "sweep.yaml"


def _rows(path):
    return list(csv.DictReader(io.StringIO(Path(path).read_text())))


def test_expand_is_deterministic_and_complete(tmp_path):
    spec = load_sweep(_make_sweep(tmp_path))
    cases = [c.to_dict() for c in load_case_manifest(spec.cases)]
    runs = expand_runs(spec, cases)
    assert len(runs) == 3 * 3
    assert [r.run_id for r in runs] == [r.run_id for r in expand_runs(spec, cases)]
    assert {r.method for r in runs} == {"coarse", "tau_f=0.2", "tau_f=0.4"}


def test_local_sweep_records_failures_and_tables(tmp_path):
    spec = load_sweep(_make_sweep(tmp_path))
    results = run_sweep(spec, run_fn=FAKE)
    rows = _rows(tmp_path / "runs" / "results.csv")
    assert len(rows) == 9 and len({r["run_id"] for r in rows}) == 9
    failed = [r for r in rows if r["status"] == "failed"]
    assert len(failed) == 3 and all("fails on purpose" in r["error"] for r in failed)
    assert all(r["dino"] for r in rows if r["status"] == "ok")
    md = (tmp_path / "runs" / "table1.md").read_text()
    assert "DINO" in md and "D-RMSE" in md and "pose" in md and "coarse" in md
    assert "\\begin{tabular}" in (tmp_path / "runs" / "table1.tex").read_text()
    assert (tmp_path / "runs" / "plot_enhance_tau_f.png").is_file()
    # The mean in the table is the mean of the ok runs of that method.
    ok = [r for r in results if r["method"] == "coarse" and r["status"] == "ok"]
    mean = np.mean([r["metrics"]["dino"] for r in ok])
    assert f"{mean:.3f}" in [line for line in md.splitlines() if line.startswith("| coarse")][0]
    assert "tau_f=0.4" in md
    # A second sweep into the same root without --resume is refused; with it nothing re-runs.
    with pytest.raises(InputError, match="--resume"):
        run_sweep(spec, run_fn=FAKE)
    before = (tmp_path / "runs" / results[0]["run_id"] / "result.json").stat().st_mtime_ns
    run_sweep(spec, run_fn=FAKE, resume=True)
    assert (tmp_path / "runs" / results[0]["run_id"] / "result.json").stat().st_mtime_ns == before


def test_interrupted_sweep_resumes_to_the_same_csv(tmp_path):
    sweep = _make_sweep(tmp_path)
    env = dict(os.environ, SCULPTJAX_TEST_SLOW="0.7", PYTHONPATH=str(REPO))
    cmd = [sys.executable, "-m", "sculptjax", "sweep", str(sweep), "--run-fn", FAKE]
    proc = subprocess.Popen(cmd, env=env, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    root = tmp_path / "runs"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(root.glob("*/result.json"))) < 2:
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = len(list(root.glob("*/result.json")))
    assert 2 <= done < 9, done
    assert not (root / "results.csv").exists()
    rc = subprocess.run(cmd + ["--resume"], env=dict(env, SCULPTJAX_TEST_SLOW="0"), cwd=REPO,
                        capture_output=True, text=True)
    assert rc.returncode == 0, rc.stderr
    assert f"{done} already done" in rc.stderr.replace("\n", " ")
    fresh = load_sweep(sweep)
    run_sweep(fresh, run_fn=FAKE, run_root=tmp_path / "fresh")
    assert (root / "results.csv").read_text() == (tmp_path / "fresh" / "results.csv").read_text()


RAY_SCRIPT = """
import sys
import ray
from sculptjax.sweep import load_sweep, run_sweep
sweep, root, fn, repo = sys.argv[1:5]
ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
         runtime_env={"env_vars": {"PYTHONPATH": repo}})
spec = load_sweep(sweep)
run_sweep(spec, run_fn=fn, run_root=root, executor="ray", max_runs=4)
assert len(list(__import__("pathlib").Path(root).glob("*/result.json"))) == 4
run_sweep(spec, run_fn=fn, run_root=root, executor="ray", resume=True)
ray.shutdown()
"""


def test_ray_executor_matches_local(tmp_path):
    # Ray forks workers: run it in a fresh interpreter, away from this process's JAX/torch threads.
    sweep = _make_sweep(tmp_path)
    run_sweep(load_sweep(sweep), run_fn=FAKE, run_root=tmp_path / "local")
    proc = subprocess.run([sys.executable, "-c", RAY_SCRIPT, str(sweep), str(tmp_path / "ray"), FAKE, str(REPO)],
                          cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)), capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (tmp_path / "ray" / "results.csv").read_text() == (tmp_path / "local" / "results.csv").read_text()


@pytest.mark.parametrize("edit,match", [
    ({"grid": {"enhance.tau_f": []}}, "empty"),
    ({"bogus": 1}, "unknown keys"),
    ({"executor": "slurm"}, "executor"),
    ({"group_size": 0}, "group_size"),
])
def test_bad_sweeps(tmp_path, edit, match):
    with pytest.raises(ConfigError, match=match):
        load_sweep(_make_sweep(tmp_path, **edit))


def test_bad_manifests(tmp_path):
    _make_cases(tmp_path)
    d = yaml.safe_load((tmp_path / "cases.yaml").read_text())
    d["cases"][0]["image"] = "missing.png"
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(InputError, match="missing.png"):
        load_case_manifest(tmp_path / "bad.yaml")
    d["cases"][0]["image"] = "a_pose.png"
    d["cases"][0]["category"] = "juggling"
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(ConfigError, match="juggling"):
        load_case_manifest(tmp_path / "bad.yaml")


def test_unwritable_run_root(tmp_path):
    spec = load_sweep(_make_sweep(tmp_path))
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(InputError):
        run_sweep(spec, run_fn=FAKE, run_root=blocker / "runs")


def test_run_function_companions_validate_and_group_runs(tmp_path):
    """The runner validates and groups only through the run function's companions."""
    grouped = "tests.sweep.fake_runs:grouped_run"
    spec = load_sweep(_make_sweep(tmp_path, group_size=4))
    results = run_sweep(spec, run_fn=grouped)
    assert len(results) == 9
    groups = sorted(int(p.read_text()) for p in (tmp_path / "runs").glob("*/group.txt"))
    assert groups == [2, 2, 2]  # per case its two tau_f runs, in one call; the coarse run alone
    # the failing case's group fails as a whole and is redone run by run: each records its error
    assert [r["case"] for r in results if r["status"] == "failed"] == ["c_fail"] * 3
    for d in ("bad", "plain"):
        (tmp_path / d).mkdir()
    bad = load_sweep(_make_sweep(tmp_path / "bad", run_root=str(tmp_path / "bad_runs")), ["bad=1"])
    with pytest.raises(ConfigError, match="bad is not a key"):
        run_sweep(bad, run_fn=grouped)
    assert not list((tmp_path / "bad_runs").glob("*/result.json"))
    # without companions nothing is grouped: the same sweep writes no group file
    run_sweep(load_sweep(_make_sweep(tmp_path / "plain", group_size=4, run_root=str(tmp_path / "plain_runs"))),
              run_fn=FAKE)
    assert not list((tmp_path / "plain_runs").glob("*/group.txt"))
