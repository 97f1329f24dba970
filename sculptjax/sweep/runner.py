"""The resumable sweep runner.

Each run writes ``RUN_ROOT/<run_id>/result.json`` last (atomically), so a run with that file is
complete and one without it is partial and is redone (its stages' own caches still apply). A run
that raises is recorded with ``status: failed`` and its error, and the others go on. Results are
gathered from the result files, in the order of the run list, so an interrupted and resumed sweep
gives the same CSV as an uninterrupted one.

The runner reaches the pipeline only through the run function, named ``module:function`` so that
Ray workers can import it (``DEFAULT_RUN_FN``), and the built-in cases only through
``BUILTIN_CASES_FN``. A run function may carry optional companions, found as its attributes:
``validate(base, overrides)`` checks every run's config before the sweep starts;
``group_key(case, base, overrides)`` and ``run_group(case, overrides_list, base, run_dirs)`` batch
runs that differ only in traced knobs (``pipeline/sweep_run.py``). Without them each run stands
alone and nothing is checked in advance.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import traceback
from pathlib import Path
from typing import Callable, List, Optional

from rich.console import Console

from sculptjax.errors import ConfigError, InputError, SculptError
from sculptjax.io.atomic import atomic_path, ensure_writable_dir
from sculptjax.sweep.spec import Run, SweepSpec, expand_runs, override_sets

__all__ = ["run_sweep", "execute_run", "execute_batch", "group_runs", "DEFAULT_RUN_FN", "BUILTIN_CASES_FN",
           "load_run_fn", "read_result"]

DEFAULT_RUN_FN = "sculptjax.pipeline.sweep_run:sculpt_run"
BUILTIN_CASES_FN = "sculptjax.demo.builtin_cases:write_builtin_cases"
"""Writes the built-in cases into a folder and returns their manifest (``cases: builtin``)."""


def load_run_fn(path: str) -> Callable:
    """Import ``module:function``."""
    mod, _, fn = path.partition(":")
    try:
        return getattr(importlib.import_module(mod), fn)
    except (ImportError, AttributeError) as e:
        raise ConfigError(f"cannot import the run function {path!r}: {e}") from None


def read_result(run_dir) -> Optional[dict]:
    p = Path(run_dir) / "result.json"
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text())
    except ValueError:
        return None


def _result_of(run: dict) -> dict:
    return {"run_id": run["run_id"], "case": run["case"]["name"], "category": run["case"].get("category", ""),
            "method": run["method"], "knobs": run.get("knobs", {}), "overrides": list(run["overrides"])}


def _write_result(run_dir: Path, result: dict) -> dict:
    with atomic_path(run_dir / "result.json") as tmp:
        tmp.write_text(json.dumps(result, indent=1, sort_keys=True, default=str))
    return result


def execute_run(run: dict, run_root: str, run_fn: str = DEFAULT_RUN_FN) -> dict:
    """Run one sweep run in its folder and write its result.json; never raises for a failed run.

    ``run`` is ``dataclasses.asdict(Run)`` (plain data, so Ray can ship it). The run function is
    called as ``fn(case: dict, overrides: tuple, base: str|None, run_dir: Path) -> metrics dict``.
    """
    run_dir = Path(run_root) / run["run_id"]
    run_dir.mkdir(parents=True, exist_ok=True)
    result = _result_of(run)
    try:
        metrics = load_run_fn(run_fn)(run["case"], tuple(run["overrides"]), run.get("base"), run_dir)
        result.update(status="ok", metrics=metrics or {}, error="")
    except SculptError as e:
        result.update(status="failed", metrics={}, error=f"{type(e).__name__}: {' '.join(str(e).split())}")
    except Exception as e:  # a bug in a run must not stop the sweep; keep the traceback
        (run_dir / "traceback.txt").write_text(traceback.format_exc())
        result.update(status="failed", metrics={}, error=f"{type(e).__name__}: {' '.join(str(e).split())}")
    return _write_result(run_dir, result)


def execute_batch(batch: List[dict], run_root: str, run_fn: str = DEFAULT_RUN_FN) -> List[dict]:
    """Run a batch of runs; a batch of several is a traced-knob group (``group_runs``) and runs
    through the run function's ``run_group`` (the pipeline's: one vmapped enhancement for all).

    If the group fails as a whole (missing weights, a bug), each run is redone on its own, so that
    each records its own result or error; the stages the group finished stay cached.
    """
    run_group = getattr(load_run_fn(run_fn), "run_group", None) if len(batch) > 1 else None
    if run_group is None:
        return [execute_run(r, run_root, run_fn) for r in batch]
    dirs = [Path(run_root) / r["run_id"] for r in batch]
    for d in dirs:
        d.mkdir(parents=True, exist_ok=True)
    try:
        metrics = run_group(batch[0]["case"], [tuple(r["overrides"]) for r in batch], batch[0].get("base"), dirs)
    except Exception:
        (dirs[0] / "group_traceback.txt").write_text(traceback.format_exc())
        return [execute_run(r, run_root, run_fn) for r in batch]
    return [_write_result(d, dict(_result_of(r), status="ok", metrics=m or {}, error=""))
            for r, d, m in zip(batch, dirs, metrics)]


def group_runs(runs: List[Run], max_size: int, run_fn: str = DEFAULT_RUN_FN) -> List[List[Run]]:
    """Batches of runs, in order of first appearance: runs with the same ``group_key`` of the run
    function (the pipeline's: runs that differ only in traced knobs) share a batch of at most
    ``max_size``; others stand alone, and all do for a run function without ``group_key``."""
    group_key = getattr(load_run_fn(run_fn), "group_key", None) if max_size > 1 else None
    groups: dict = {}
    for r in runs:
        key = group_key(r.case, r.base, r.overrides) if group_key is not None else None
        groups.setdefault(key if key is not None else ("alone", r.run_id), []).append(r)
    return [g[i:i + max_size] for g in groups.values() for i in range(0, len(g), max_size)]


def _validate_configs(spec: SweepSpec, run_fn: str) -> None:
    """Check every run's config with the run function's ``validate`` before any run starts (and
    before any case is written): an unknown key or a bad value fails the sweep at once, naming the
    key and the run."""
    validate = getattr(load_run_fn(run_fn), "validate", None)
    if validate is None:
        return
    seen = set()
    for method, ov, _ in override_sets(spec):
        overrides = tuple(spec.overrides) + ov
        if overrides in seen:
            continue
        seen.add(overrides)
        try:
            validate(spec.base, overrides)
        except ConfigError as e:
            raise ConfigError(f"sweep run {method!r} (overrides {list(overrides)}): {e}") from None


def _cases_of(spec: SweepSpec, run_root: Path) -> List[dict]:
    from sculptjax.sweep.cases import load_case_manifest

    if spec.cases == "builtin":
        manifest = load_run_fn(BUILTIN_CASES_FN)(run_root / "_builtin_cases")
    else:
        manifest = spec.cases
    return [c.to_dict() for c in load_case_manifest(manifest)]


def run_sweep(spec: SweepSpec, *, resume: bool = False, executor: str | None = None,
              address: str | None = None, run_fn: str = DEFAULT_RUN_FN, run_root=None,
              max_runs: int | None = None, console: Console | None = None) -> List[dict]:
    """Run (or resume) a sweep and gather its results; returns one result dict per run, in order.

    ``max_runs`` stops after that many runs were executed in this call (for tests of resuming).
    """
    console = console or Console(stderr=True)
    root = Path(run_root or spec.run_root)
    marker = root / "sweep.json"
    if marker.is_file() and not resume:
        raise InputError(f"{root} already holds a sweep; pass --resume to continue it, or choose another run root")
    _validate_configs(spec, run_fn)
    cases = None if spec.cases == "builtin" else _cases_of(spec, root)  # a bad manifest fails first
    root = ensure_writable_dir(root)
    runs = expand_runs(spec, cases if cases is not None else _cases_of(spec, root))
    with atomic_path(marker) as tmp:
        tmp.write_text(json.dumps({"name": spec.name, "runs": [r.run_id for r in runs]}, indent=1))
    todo = [r for r in runs if (read_result(root / r.run_id) or {}).get("run_id") != r.run_id]
    if max_runs is not None:
        todo = todo[:max_runs]
    console.print(f"sweep {spec.name}: {len(runs)} runs, {len(runs) - len(todo)} already done, {len(todo)} to run")
    kind = executor or spec.executor
    from sculptjax.sweep.executors import make_executor

    ex = make_executor(kind, address=address, resources=spec.resources)
    batches = group_runs(todo, spec.group_size, run_fn)
    ex.map(execute_batch, [[dataclasses.asdict(r) for r in b] for b in batches], str(root), run_fn,
           console=console)
    results = [read_result(root / r.run_id) for r in runs]
    from sculptjax.sweep.gather import write_outputs

    write_outputs(root, [r for r in results if r is not None], spec)
    return [r for r in results if r is not None]
