"""The sweep runner over the real pipeline on built-in cases (coarse rendering, no weights)."""

import csv
import io
from pathlib import Path

import pytest
import yaml

from sculptjax.sweep import load_case_manifest, load_sweep, run_sweep, save_case_manifest

pytestmark = pytest.mark.heavy  # collected first (tests/conftest.py)

REPO = Path(__file__).resolve().parents[2]


def test_coarse_sweep_over_builtin_cases(builtin_cases, tmp_path):
    cases = load_case_manifest(builtin_cases)
    subset = [c for c in cases if c.category in ("rotation", "translation")]
    manifest = save_case_manifest(subset, tmp_path / "subset.yaml")
    d = yaml.safe_load((REPO / "configs" / "sweeps" / "coarse_smoke.yaml").read_text())
    d.update(base=str(REPO / "configs" / "pipeline" / "default.yaml"), cases=str(manifest),
             run_root=str(tmp_path / "runs"))
    (tmp_path / "sweep.yaml").write_text(yaml.safe_dump(d))
    results = run_sweep(load_sweep(tmp_path / "sweep.yaml"))
    assert [r["status"] for r in results] == ["ok"] * 4, [r["error"] for r in results]
    rows = list(csv.DictReader(io.StringIO((tmp_path / "runs" / "results.csv").read_text())))
    assert {r["case"] for r in rows} == {"creature_rotation", "creature_translation"}
    for r in results:
        run = tmp_path / "runs" / r["run_id"]
        assert (run / "render" / "coarse.png").is_file() and (run / "sheet.png").is_file()


def test_unknown_override_fails_before_any_run(builtin_cases, tmp_path):
    import pytest

    from sculptjax.errors import ConfigError

    cases = load_case_manifest(builtin_cases)
    manifest = save_case_manifest(cases[:1], tmp_path / "one.yaml")
    d = {"name": "bad", "base": str(REPO / "configs" / "pipeline" / "default.yaml"), "cases": str(manifest),
         "runs": [{"method": "typo", "overrides": ["enhance.params.tau_g=0.3"]}], "run_root": str(tmp_path / "runs")}
    (tmp_path / "sweep.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(ConfigError, match="tau_g"):
        run_sweep(load_sweep(tmp_path / "sweep.yaml"))
    assert not list((tmp_path / "runs").glob("*/result.json"))


def test_traced_knob_groups_and_a_failing_group_records_each_run(builtin_cases, tmp_path):
    """group_runs batches runs differing only in traced knobs (at most group_size); a group that
    fails (here: no SDXL folders) is redone run by run, each recording its own error."""
    from sculptjax.sweep.runner import group_runs
    from sculptjax.sweep.spec import expand_runs

    cases = load_case_manifest(builtin_cases)
    manifest = save_case_manifest([c for c in cases if c.category == "rotation"], tmp_path / "one.yaml")
    d = {"name": "taus", "base": str(REPO / "configs" / "pipeline" / "default.yaml"), "cases": str(manifest),
         "run_root": str(tmp_path / "runs"), "overrides": ["evaluate.enabled=false"],
         "grid": {"enhance.params.tau_f": [0.0, 0.5, 1.0]},
         "runs": [{"method": "coarse", "overrides": ["enhance.method=coarse"]},
                  {"method": "steps", "overrides": ["enhance.params.num_inference_steps=7"]}]}
    (tmp_path / "sweep.yaml").write_text(yaml.safe_dump(d))
    spec = load_sweep(tmp_path / "sweep.yaml")
    runs = expand_runs(spec, [c.to_dict() for c in load_case_manifest(manifest)])
    sizes = sorted(len(b) for b in group_runs(runs, 8))
    assert sizes == [1, 1, 3]  # coarse alone, another step count alone, the three taus together
    assert sorted(len(b) for b in group_runs(runs, 2)) == [1, 1, 1, 2]
    assert all(len(b) == 1 for b in group_runs(runs, 1))
    d.update(grid={"enhance.params.tau_f": [0.0, 0.5]}, runs=[])
    (tmp_path / "sweep.yaml").write_text(yaml.safe_dump(d))
    results = run_sweep(load_sweep(tmp_path / "sweep.yaml"))
    assert [r["status"] for r in results] == ["failed", "failed"]
    assert all("stable-diffusion-xl-base-1.0" in r["error"] for r in results)
    assert len(list((tmp_path / "runs").glob("*/group_traceback.txt"))) == 1
    for r in results:
        assert (tmp_path / "runs" / r["run_id"] / "render" / "coarse.png").is_file()
