"""Runs that differ only in traced knobs, enhanced by one compiled, vmapped call.

The runs of a group agree on every stage before the enhancement, so those stages run once, in the
first run's folder, and are copied into the others' (their stage records re-pointed at the copies).
One ``enhance_photo_grid`` call then enhances for every knob setting (the settings split across the
run's devices), and each run finishes through
``sculpt`` with its image given. Its enhance stage gets the hash a run of its own would get, so a
later plain re-run of any of them finds the stage cached.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path
from typing import List, Optional, Sequence

from rich.console import Console

from sculptjax.config import config_hash, config_to_dict
from sculptjax.pipeline.enhance_fn import TRACED_KNOBS
from sculptjax.pipeline.enhance_stage import enhance_inputs, enhance_params, resize_image
from sculptjax.pipeline.sculpt import STAGES, load_pipeline_config, sculpt

__all__ = ["traced_group_key", "sculpt_group", "GROUPED_KEYS"]

GROUPED_KEYS = tuple(f"enhance.params.{k}" for k in TRACED_KNOBS)
"""The config keys a group's runs may differ in."""

_BEFORE_ENHANCE = STAGES[:STAGES.index("enhance")]


def traced_group_key(case: dict, base: Optional[str], overrides: Sequence[str]) -> Optional[str]:
    """A key equal for runs that differ only in ``GROUPED_KEYS``; None for a run without enhancement."""
    return _group_key(case, load_pipeline_config(base, overrides))


def _group_key(case: dict, cfg) -> Optional[str]:
    if cfg.enhance.method == "coarse" or (cfg.stop_after is not None and cfg.stop_after in _BEFORE_ENHANCE):
        return None
    d = config_to_dict(cfg)
    for k in TRACED_KNOBS:
        d["enhance"]["params"].pop(k)
    return config_hash("traced-group", case, d)


def _copy_stages(src: Path, dst: Path, names) -> None:
    """Copy the stage folders ``names`` of run ``src`` into run ``dst``, re-pointing their records."""
    for name in names:
        rec = src / name / "stage.json"
        if not rec.is_file():
            continue
        shutil.copytree(src / name, dst / name, dirs_exist_ok=True)
        d = json.loads(rec.read_text())
        for k, v in d.get("files", {}).items():
            p = Path(v)
            if p.is_relative_to(src / name):
                d["files"][k] = str(dst / name / p.relative_to(src / name))
        (dst / name / "stage.json").write_text(json.dumps(d, indent=1, default=str))


def sculpt_group(case: dict, overrides: Sequence[Sequence[str]], base: Optional[str], run_dirs,
                 enhance_cache=None) -> List[dict]:
    """Run the pipeline for runs differing only in traced knobs; their metrics, in order.

    ``case``: a case dict (``Case.to_dict()``); ``overrides[i]`` and ``run_dirs[i]``: run i's
    overrides on ``base`` and folder; ``enhance_cache``: see ``sculpt``.
    Raises ValueError when the runs are not one group.
    """
    cfgs = [load_pipeline_config(base, o) for o in overrides]
    keys = {_group_key(case, c) for c in cfgs}
    if len(keys) != 1 or None in keys:
        raise ValueError("sculpt_group: the runs differ in more than the traced knobs " + str(GROUPED_KEYS))
    run_dirs = [Path(d) for d in run_dirs]
    quiet = Console(stderr=True, quiet=True)
    kw = dict(class_name=case["class"], edit=case["edit"], mask=case.get("mask"), mesh=case.get("mesh"),
              skeleton=case.get("skeleton"), background=case.get("background"),
              category=case.get("category", ""), console=quiet)
    first = sculpt(case["image"], cfg=dataclasses.replace(cfgs[0], stop_after="render"), run_dir=run_dirs[0], **kw)
    for d in run_dirs[1:]:
        d.mkdir(parents=True, exist_ok=True)
        _copy_stages(run_dirs[0], d, _BEFORE_ENHANCE)
    from sculptjax.pipeline.enhance_images import enhance_photo_grid

    case_d = {"class": case["class"], "category": case.get("category", "")}
    (run_dirs[0] / "enhance").mkdir(exist_ok=True)
    kwargs, params, size = enhance_inputs(cfgs[0], case_d, first.files, run_dirs[0] / "enhance", enhance_cache)
    knobs = {k: [float(getattr(enhance_params(c, case_d), k)) for c in cfgs] for k in TRACED_KNOBS}
    images = enhance_photo_grid(knobs=knobs, cfg=params, **kwargs)
    out = []
    for c, d, im in zip(cfgs, run_dirs, images):
        img = im.image if im.image.shape[:2] == tuple(size) else resize_image(im.image, tuple(size)[::-1])
        out.append(sculpt(case["image"], cfg=c, run_dir=d, enhanced=img, **kw).metrics)
    return out
