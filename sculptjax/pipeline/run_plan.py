"""The memory plan a run shows before its first stage: the planned peak beside the device's memory.

``sculpt`` calls ``show_memory_plan`` with the stage groups the run will use. ``when``:
'auto' plans only where the device reports a memory limit (``memory_stats()["bytes_limit"]``: a
GPU or TPU; the CPU reports none and compiling the SDXL programs there takes minutes), 'on'
always, 'off' never. The plan is written to the run folder (``memory_plan.json``) and reused by a
re-run with the same config, precision and device.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Callable, List, Optional, Sequence

from sculptjax.errors import ConfigError
from sculptjax.pipeline.memory_plan import GIB, StagePlan, device_bytes_limit, largest, memory_warning

__all__ = ["PLAN_WHEN", "run_plan_groups", "show_memory_plan"]

PLAN_WHEN = ("auto", "on", "off")


def run_plan_groups(cfg, *, mesh_given: bool) -> List[str]:
    """The ``plan_stages.PLAN_GROUPS`` a run of ``cfg`` uses (no reconstruction with a given mesh, no
    enhancement for the 'coarse' method, no LoRA step unless it is trained, no metrics when off,
    nothing after ``cfg.stop_after``)."""
    from sculptjax.pipeline.sculpt import STAGES as order

    last = order.index(cfg.stop_after) if cfg.stop_after in order else len(order) - 1
    reaches = lambda stage: order.index(stage) <= last  # noqa: E731
    groups = ["segment"] if cfg.mask.method == "sam" else []
    if not mesh_given and reaches("reconstruct"):
        groups.append("reconstruct")
    if cfg.enhance.method != "coarse" and reaches("enhance"):
        groups += (["dreambooth"] if cfg.enhance.train_lora and not cfg.enhance.lora else []) + ["enhance"]
    if cfg.evaluate.enabled and reaches("evaluate"):
        groups.append("metrics")
    return groups


def _key(cfg, groups, precision: str, device) -> str:
    from sculptjax.config import config_to_dict

    text = json.dumps([config_to_dict(cfg), list(groups), precision, device.platform, device.device_kind],
                      sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def show_memory_plan(cfg, console, run_dir, *, groups: Sequence[str], when: str = "auto", device=None,
                     planner: Optional[Callable[..., List[StagePlan]]] = None) -> Optional[List[StagePlan]]:
    """Plan ``groups`` of ``cfg``'s flow for ``device`` (default the first local one), print the
    largest planned peak and, in one line, which stages exceed the device's memory; returns the plans
    (None when not planned). ``planner`` defaults to ``plan_stages.plan_flow``."""
    import jax

    from sculptjax.io.atomic import atomic_path
    from sculptjax.precision import resolve_precision

    if when not in PLAN_WHEN:
        raise ConfigError(f"memory plan: when={when!r} is not one of {PLAN_WHEN}")
    device = device or jax.local_devices()[0]
    limit = device_bytes_limit(device)
    if when == "off" or not groups or (when == "auto" and limit is None):
        return None
    precision = resolve_precision(getattr(cfg, "precision", "auto"), device.platform)
    cache = Path(run_dir) / "memory_plan.json"
    key = _key(cfg, groups, precision.name, device)
    plans = None
    if cache.is_file():
        saved = json.loads(cache.read_text())
        if saved.get("key") == key:
            plans = [StagePlan(**p) for p in saved["stages"]]
    if plans is None:
        if planner is None:
            from sculptjax.pipeline.plan_stages import plan_flow as planner
        console.print(f"  planning the memory of {', '.join(groups)} ({precision.name}, {device.device_kind}) ...")
        plans = planner(cfg, precision, None, only=list(groups))
        with atomic_path(cache) as tmp:
            tmp.write_text(json.dumps({"key": key, "stages": [p.to_dict() for p in plans]}, indent=1))
    top = largest(plans)
    have = "reports no memory limit" if limit is None else f"has {limit / GIB:.1f} GiB"
    console.print(f"  memory plan   peak {top.peak_bytes / GIB:.1f} GiB ({top.stage}, {precision.name}); "
                  f"the device {have}")
    warning = memory_warning(plans, limit)
    if warning:
        console.print(f"  warning: {warning}")
    return plans
