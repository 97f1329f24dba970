"""The pipeline as a sweep run function: ``sculptjax.pipeline.sweep_run:sculpt_run``.

The sweep runner (``sweep/runner.py``) knows the pipeline only by that name. Besides the call for
one run, the function carries the optional companions the runner looks for:
``validate(base, overrides)`` (raise ConfigError for a bad config before any run starts),
``group_key(case, base, overrides)`` (equal for runs that may share one traced-knob group, None
for a run that stands alone) and ``run_group(case, overrides_list, base, run_dirs)`` (the metrics
of such a group's runs, in order). Overrides ``edit.ops[i]...=v`` set numbers of the case's edit
spec (``pipeline/edit_axes.py``); the others are the pipeline config's.
"""

from __future__ import annotations

from typing import Sequence

from rich.console import Console

from sculptjax.pipeline.edit_axes import parse_edit_override, split_edit_overrides
from sculptjax.pipeline.group import sculpt_group, traced_group_key
from sculptjax.pipeline.sculpt import load_pipeline_config, sculpt

__all__ = ["sculpt_run", "validate_run"]


def sculpt_run(case: dict, overrides: Sequence[str], base, run_dir) -> dict:
    """The sweep runner's run function: a case dict, overrides and a base YAML -> metrics."""
    config, numbers = split_edit_overrides(overrides)
    cfg = load_pipeline_config(base, config)
    res = sculpt(case["image"], class_name=case["class"], edit=case["edit"], cfg=cfg, run_dir=run_dir,
                 mask=case.get("mask"), mesh=case.get("mesh"), skeleton=case.get("skeleton"),
                 background=case.get("background"), category=case.get("category", ""),
                 console=Console(stderr=True, quiet=True), edit_numbers=numbers)
    return res.metrics


def validate_run(base, overrides: Sequence[str]) -> None:
    """Build a run's pipeline config and parse its edit numbers; raises ConfigError naming an
    unknown key or a bad value (an edit path is checked against each case's spec when it runs)."""
    config, numbers = split_edit_overrides(overrides)
    load_pipeline_config(base, config)
    for o in numbers:
        parse_edit_override(o)


sculpt_run.validate = validate_run
sculpt_run.group_key = traced_group_key
sculpt_run.run_group = sculpt_group
