"""Edit numbers as sweep axes: ``edit.ops[i]...=v`` overrides, their errors, and a sweep over a
rotation's degrees whose coarse renders come from one vmapped call and equal per-value runs."""

import csv
import io
from pathlib import Path

import numpy as np
import pytest
import yaml

from sculptjax.deform import edit_params, parse_edit_spec
from sculptjax.errors import ConfigError
from sculptjax.io import load_image
from sculptjax.pipeline.edit_axes import edit_number_paths, edit_numbers, parse_edit_override, split_edit_overrides
from sculptjax.sweep import load_case_manifest, load_sweep, run_sweep, save_case_manifest

pytestmark = pytest.mark.heavy  # collected first (tests/conftest.py)

REPO = Path(__file__).resolve().parents[2]
DEGREES = [0, 20, 40]

SPEC = parse_edit_spec("""
edits:
  - {op: rotate, axis: z, degrees: 42}
  - {op: pose, joint: left_elbow, rotate_deg: [45, 0, 0]}
  - {op: cage, offset: 0.05, move: [{vertex: 0, by: [0.0, 0.0, 0.15]}, {vertex: 1, by: [0.1, 0.0, 0.0]}]}
""")


def test_split_and_parse():
    cfg, nums = split_edit_overrides(["enhance.method=coarse", "edit.ops[0].degrees=30", "seed=1"])
    assert cfg == ("enhance.method=coarse", "seed=1") and nums == ("edit.ops[0].degrees=30",)
    i, steps, v = parse_edit_override("edit.ops[2].move[1].by[0]=-0.25")
    assert (i, steps, float(v)) == (2, ("move", 1, "by", 0), -0.25)
    i, steps, v = parse_edit_override("edit.ops[1].rotate_deg=[1, 2, 3]")
    assert (i, steps) == (1, ("rotate_deg",)) and v.tolist() == [1.0, 2.0, 3.0]


def test_numbers_set_their_leaf_and_nothing_else():
    p = edit_numbers(SPEC, ["edit.ops[0].degrees=30", "edit.ops[1].rotate_deg[2]=-15",
                            "edit.ops[2].move[1].by=[0, 0.5, 0]"])
    base = edit_params(SPEC)
    assert float(p[0]["degrees"]) == 30.0 and float(base[0]["degrees"]) == 42.0
    np.testing.assert_array_equal(np.asarray(p[1]["rotate_deg"]), [45.0, 0.0, -15.0])
    np.testing.assert_array_equal(np.asarray(p[2]["move"][1]["by"]), [0.0, 0.5, 0.0])
    np.testing.assert_array_equal(np.asarray(p[2]["move"][0]["by"]), np.asarray(base[2]["move"][0]["by"]))
    assert edit_number_paths(p)[:2] == ["edit.ops[0].degrees", "edit.ops[1].rotate_deg (shape (3,))"]


@pytest.mark.parametrize("override, match", [
    ("edit.ops[0]=3", "write edit.ops"),
    ("edit.op[0].degrees=3", "write edit.ops"),
    ("edit.ops[0].degrees=abc", "a number or a list"),
    ("edit.ops[0].degrees=.nan", "finite numbers"),
    ("edit.ops[5].degrees=3", "has no op"),
    ("edit.ops[0].axis=3", r"no traced number 'axis'.*settable: edit.ops\[0\].degrees"),
    ("edit.ops[1].rotate_deg=3", r"shape \(3,\)"),
    ("edit.ops[1].rotate_deg[3]=3", "no traced number 3"),
    ("edit.ops[2].move[0].vertex=3", "no traced number 'vertex'"),
])
def test_bad_edit_overrides_name_the_override(override, match):
    with pytest.raises(ConfigError, match=match):
        edit_numbers(SPEC, [override])


@pytest.fixture(scope="module")
def degree_sweep(builtin_cases, tmp_path_factory):
    """A grid over the rotation case's degrees, coarse rendering (no weights), run as one group."""
    tmp = tmp_path_factory.mktemp("edit_sweep")
    case = [c for c in load_case_manifest(builtin_cases) if c.category == "rotation"]
    manifest = save_case_manifest(case, tmp / "one.yaml")
    d = {"name": "degrees", "base": str(REPO / "configs" / "pipeline" / "default.yaml"), "cases": str(manifest),
         "run_root": str(tmp / "runs"), "overrides": ["evaluate.enabled=false", "enhance.method=coarse"],
         "grid": {"edit.ops[0].degrees": DEGREES}}
    (tmp / "sweep.yaml").write_text(yaml.safe_dump(d))
    spec = load_sweep(tmp / "sweep.yaml")
    return spec, run_sweep(spec), tmp, case[0]


def test_edit_axis_runs_as_one_group(degree_sweep):
    from sculptjax.sweep.runner import group_runs
    from sculptjax.sweep.spec import expand_runs

    spec, results, tmp, case = degree_sweep
    assert [r["status"] for r in results] == ["ok"] * 3, [r["error"] for r in results]
    runs = expand_runs(spec, [case.to_dict()])
    assert [len(b) for b in group_runs(runs, 8)] == [3]
    assert not list((tmp / "runs").glob("*/group_traceback.txt"))  # the group itself succeeded


def test_grid_renders_equal_per_value_runs(degree_sweep):
    from sculptjax.pipeline.sweep_run import sculpt_run

    spec, results, tmp, case = degree_sweep
    grid = [load_image(tmp / "runs" / r["run_id"] / "render" / "rgb.png")[0] for r in results]
    for a, b in zip(grid, grid[1:]):
        assert np.abs(a - b).max() > 0.2  # each value turned the creature
    for k in (0, 2):  # a plain run of its own: the same image, to the last PNG level but a few edge pixels
        alone = tmp / f"alone{k}"
        sculpt_run(case.to_dict(), tuple(results[k]["overrides"]), spec.base, alone)
        own = load_image(alone / "render" / "rgb.png")[0]
        diff = np.abs(own - grid[k])
        assert diff.max() <= 1.5 / 255 or np.mean(diff > 1.5 / 255) < 2e-3
        assert (alone / "edit" / "edit_log.txt").read_text().startswith(f"numbers: edit.ops[0].degrees={DEGREES[k]}")


def test_results_gain_the_edit_columns(degree_sweep):
    _, results, tmp, _ = degree_sweep
    rows = list(csv.DictReader(io.StringIO((tmp / "runs" / "results.csv").read_text())))
    assert [r["edit.ops[0].degrees"] for r in rows] == [str(v) for v in DEGREES]
    assert [r["method"] for r in rows] == [f"degrees={v}" for v in DEGREES]
    assert [r["knobs"] for r in results] == [{"edit.ops[0].degrees": str(v)} for v in DEGREES]


def test_bad_edit_path_fails_the_run_with_its_name(builtin_cases, tmp_path):
    case = [c for c in load_case_manifest(builtin_cases) if c.category == "rotation"]
    manifest = save_case_manifest(case, tmp_path / "one.yaml")
    d = {"name": "bad", "base": str(REPO / "configs" / "pipeline" / "default.yaml"), "cases": str(manifest),
         "run_root": str(tmp_path / "runs"), "overrides": ["evaluate.enabled=false", "enhance.method=coarse"],
         "runs": [{"method": "bad", "overrides": ["edit.ops[0].radians=3"]}]}
    (tmp_path / "sweep.yaml").write_text(yaml.safe_dump(d))
    results = run_sweep(load_sweep(tmp_path / "sweep.yaml"))
    assert results[0]["status"] == "failed" and "radians" in results[0]["error"]
    d["runs"] = [{"method": "bad", "overrides": ["edit.ops[0]degrees=3"]}]
    (tmp_path / "sweep.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(ConfigError, match="write edit.ops"):
        run_sweep(load_sweep(tmp_path / "sweep.yaml"), resume=True)
