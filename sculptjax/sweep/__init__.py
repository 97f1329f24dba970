"""Resumable sweeps over benchmark cases, with local and Ray executors."""

from sculptjax.sweep.cases import CATEGORIES, Case, load_case_manifest, load_official_cases, save_case_manifest
from sculptjax.sweep.gather import results_csv, table1, write_outputs
from sculptjax.sweep.runner import execute_run, run_sweep
from sculptjax.sweep.spec import Run, SweepSpec, expand_runs, load_sweep

__all__ = ["CATEGORIES", "Case", "load_case_manifest", "load_official_cases", "save_case_manifest",
           "results_csv", "table1", "write_outputs", "execute_run", "run_sweep", "Run", "SweepSpec",
           "expand_runs", "load_sweep"]
