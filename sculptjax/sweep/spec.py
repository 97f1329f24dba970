"""Sweep specs: a base config, a grid or list of overrides, a case manifest, an executor.

A sweep YAML::

    name: tau_sweep
    base: configs/pipeline/default.yaml     # relative to the sweep file (or absolute)
    cases: builtin                          # 'builtin' or a case manifest path
    grid:                                   # cartesian product of override values ...
      enhance.tau_f: [0.2, 0.4]
      enhance.tau_a: [0.5]
    runs:                                   # ... and/or an explicit list of labelled override sets
      - {method: coarse, overrides: [enhance.method=coarse]}
    executor: local                         # local | ray
    run_root: runs/tau_sweep                # relative to the current directory

``expand_runs`` turns it into Run records whose id is a content hash of (case, config), so a
completed run is recognised wherever it lies in the list.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import yaml

from sculptjax.errors import ConfigError, InputError

__all__ = ["SweepSpec", "Run", "load_sweep", "expand_runs", "override_sets"]

_KEYS = {"name", "base", "cases", "grid", "runs", "executor", "run_root", "resources", "overrides", "group_size"}


@dataclass(frozen=True)
class Run:
    """One run of a sweep: a case, a method label and the overrides on top of the base config."""

    run_id: str
    case: dict
    method: str
    overrides: Tuple[str, ...]
    base: Optional[str]
    knobs: Dict[str, str] = field(default_factory=dict)


@dataclass
class SweepSpec:
    name: str
    base: Optional[str]
    cases: str
    grid: Dict[str, list]
    runs: List[dict]
    executor: str = "local"
    run_root: str = "runs/sweep"
    overrides: List[str] = field(default_factory=list)
    resources: Dict[str, float] = field(default_factory=lambda: {"num_cpus": 1, "num_gpus": 0})
    # runs differing only in traced knobs share one vmapped enhancement call, at most this many (1: never)
    group_size: int = 8


def load_sweep(path, extra_overrides=()) -> SweepSpec:
    """Read a sweep YAML; ``extra_overrides`` (key=value) apply to every run."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"sweep file {p} does not exist")
    try:
        d = yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"sweep file {p} is not valid YAML: {e}") from None
    if not isinstance(d, dict):
        raise ConfigError(f"sweep file {p} must be a mapping")
    unknown = set(d) - _KEYS
    if unknown:
        raise ConfigError(f"sweep file {p}: unknown keys {sorted(unknown)}; allowed: {sorted(_KEYS)}")
    grid = d.get("grid") or {}
    if not isinstance(grid, dict) or any(not isinstance(v, list) for v in grid.values()):
        raise ConfigError(f"sweep file {p}: 'grid' must map keys to lists of values")
    for k, v in grid.items():
        if not v:
            raise ConfigError(f"sweep file {p}: grid key {k!r} has an empty list of values (the grid is empty)")
    runs = d.get("runs") or []
    if not isinstance(runs, list):
        raise ConfigError(f"sweep file {p}: 'runs' must be a list")
    if not grid and not runs:
        runs = [{"method": "base", "overrides": []}]
    base = d.get("base")
    if base is not None:
        bp = Path(base)
        bp = bp if bp.is_absolute() else (p.parent / bp)
        if not bp.is_file():
            raise InputError(f"sweep file {p}: base config {bp} does not exist")
        base = str(bp.resolve())
    cases = d.get("cases", "builtin")
    if not isinstance(cases, str) or not cases:
        raise ConfigError(f"sweep file {p}: 'cases' must be 'builtin' or the path of a case manifest, "
                          f"got {cases!r}")
    if cases != "builtin":
        cp = Path(cases)
        cp = cp if cp.is_absolute() else p.parent / cp
        if not cp.is_file():
            raise InputError(f"sweep file {p}: case manifest {cp} does not exist")
        cases = str(cp.resolve())
    ex = d.get("executor", "local")
    if ex not in ("local", "ray"):
        raise ConfigError(f"sweep file {p}: executor must be 'local' or 'ray', got {ex!r}")
    overrides = d.get("overrides") or []
    if not isinstance(overrides, list) or not all(isinstance(o, str) for o in overrides):
        raise ConfigError(f"sweep file {p}: 'overrides' must be a list of key=value strings, got {overrides!r}")
    for k, r in enumerate(runs):
        if not isinstance(r, dict) or set(r) - {"method", "overrides"}:
            raise ConfigError(f"sweep file {p}: run {k} must be a mapping with 'method' and 'overrides', got {r!r}")
        ov = r.get("overrides") or []
        if not isinstance(ov, list) or not all(isinstance(o, str) for o in ov):
            raise ConfigError(f"sweep file {p}: run {k}: 'overrides' must be a list of key=value strings, "
                              f"got {ov!r}")
    group_size = d.get("group_size", 8)
    if not isinstance(group_size, int) or isinstance(group_size, bool) or group_size < 1:
        raise ConfigError(f"sweep file {p}: group_size must be an integer >= 1, got {group_size!r}")
    return SweepSpec(name=str(d.get("name", p.stem)), base=base, cases=cases, grid=grid, runs=runs,
                     group_size=group_size,
                     executor=ex, run_root=str(d.get("run_root", f"runs/{p.stem}")),
                     overrides=list(overrides) + list(extra_overrides),
                     resources=dict(d.get("resources") or {"num_cpus": 1, "num_gpus": 0}))


def _fmt(v) -> str:
    return yaml.safe_dump(v, default_flow_style=True).strip().removesuffix("...").strip()


def override_sets(spec: SweepSpec) -> List[Tuple[str, Tuple[str, ...], Dict[str, str]]]:
    """(method label, overrides, swept knobs) of every run of ``spec`` (its list, then its grid)."""
    sets = []
    for k, r in enumerate(spec.runs):
        if not isinstance(r, dict) or set(r) - {"method", "overrides"}:
            raise ConfigError(f"sweep run {k} must be a mapping with 'method' and 'overrides'")
        ov = tuple(r.get("overrides") or [])
        sets.append((str(r.get("method", f"run{k}")), ov, {}))
    if spec.grid:
        keys = list(spec.grid)
        for values in itertools.product(*(spec.grid[k] for k in keys)):
            knobs = {k: _fmt(v) for k, v in zip(keys, values)}
            label = ",".join(f"{k.split('.')[-1]}={v}" for k, v in knobs.items())
            sets.append((label, tuple(f"{k}={v}" for k, v in knobs.items()), knobs))
    return sets


def expand_runs(spec: SweepSpec, cases: List[dict]) -> List[Run]:
    """Every (case, override set) pair as a Run, in a deterministic order (cases outer)."""
    from sculptjax.config import config_hash

    if not cases:
        raise ConfigError(f"sweep {spec.name!r} has no cases")
    base_text = Path(spec.base).read_text() if spec.base else ""
    runs = []
    for case in cases:
        for method, ov, knobs in override_sets(spec):
            overrides = tuple(spec.overrides) + ov
            digest = config_hash(case, base_text, overrides)
            runs.append(Run(f"{case['name']}__{digest[:10]}", case, method, overrides, spec.base, knobs))
    ids = [r.run_id for r in runs]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"sweep {spec.name!r} lists the same run twice (identical case and overrides)")
    return runs
