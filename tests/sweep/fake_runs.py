"""Run functions for testing the sweep runner without the pipeline (importable by Ray workers)."""

import hashlib
import os
import time

from sculptjax.errors import InputError


def metric_run(case, overrides, base, run_dir):
    """Deterministic pseudo-metrics from (case, overrides); cases named *fail* raise."""
    if os.environ.get("SCULPTJAX_TEST_SLOW"):
        time.sleep(float(os.environ["SCULPTJAX_TEST_SLOW"]))
    if "fail" in case["name"]:
        raise InputError(f"case {case['name']} fails on purpose")
    h = int(hashlib.sha256((case["name"] + "|".join(overrides)).encode()).hexdigest()[:8], 16)
    (run_dir / "artifact.txt").write_text("done")
    return {"dino": (h % 1000) / 1000, "clip_i": ((h // 1000) % 1000) / 1000, "d_rmse": (h % 97) / 10}


def grouped_run(case, overrides, base, run_dir):
    """``metric_run`` with the runner's optional companions: validate, group_key and run_group."""
    return metric_run(case, overrides, base, run_dir)


def _validate(base, overrides):
    from sculptjax.errors import ConfigError

    if any(o.startswith("bad=") for o in overrides):
        raise ConfigError("bad is not a key")


def _group_key(case, base, overrides):
    """Runs of one case that differ only in enhance.tau_f share a group."""
    return case["name"] + "|".join(o for o in overrides if not o.startswith("enhance.tau_f="))


def _run_group(case, overrides_list, base, run_dirs):
    """One call for the group: its size is logged in the first run's folder."""
    (run_dirs[0] / "group.txt").write_text(str(len(run_dirs)))
    return [metric_run(case, o, base, d) for o, d in zip(overrides_list, run_dirs)]


grouped_run.validate = _validate
grouped_run.group_key = _group_key
grouped_run.run_group = _run_group
