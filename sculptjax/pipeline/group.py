"""Runs that differ only in traced knobs or edit numbers, run by one compiled, vmapped call each.

The runs of a group agree on every stage before the enhancement, so those stages run once, in the
first run's folder, and are copied into the others' (their stage records re-pointed at the copies).
One ``enhance_photo_grid`` call then enhances for every knob setting (the settings split across the
run's devices), and each run finishes through
``sculpt`` with its image given. Its enhance stage gets the hash a run of its own would get, so a
later plain re-run of any of them finds the stage cached.

Runs that also differ in their edit spec's numbers (``edit.ops[i]...=v`` overrides,
``pipeline/edit_axes.py``) share the stages up to the inpainting; the coarse renders of all of
them come from one vmapped call of the edit program and the rasterizer (``render_edit_grid``),
each run's render stage writes its own, and the runs with equal numbers are enhanced together as
above.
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
from sculptjax.pipeline.edit_axes import render_edit_grid, split_edit_overrides
from sculptjax.pipeline.enhance_stage import enhance_inputs, enhance_params, resize_image
from sculptjax.pipeline.sculpt import STAGES, load_pipeline_config, sculpt

__all__ = ["traced_group_key", "sculpt_group", "GROUPED_KEYS"]

GROUPED_KEYS = tuple(f"enhance.params.{k}" for k in TRACED_KNOBS)
"""The config keys a group's runs may differ in (besides the values of ``edit.ops[i]...`` numbers)."""

_BEFORE_ENHANCE = STAGES[:STAGES.index("enhance")]
_BEFORE_EDIT = ("mask", "recenter", "reconstruct", "camera", "inpaint")  # the stages no edit number changes


def traced_group_key(case: dict, base: Optional[str], overrides: Sequence[str]) -> Optional[str]:
    """A key equal for runs that differ only in ``GROUPED_KEYS`` and in the values of the same edit
    numbers; None for a run that stands alone (no enhancement and no edit numbers)."""
    config, numbers = split_edit_overrides(overrides)
    return _group_key(case, load_pipeline_config(base, config), numbers)


def _group_key(case: dict, cfg, numbers: Sequence[str] = ()) -> Optional[str]:
    stop = STAGES.index(cfg.stop_after) if cfg.stop_after is not None else len(STAGES)
    if numbers and stop < STAGES.index("render"):
        return None
    if not numbers and (cfg.enhance.method == "coarse" or stop < STAGES.index("enhance")):
        return None
    d = config_to_dict(cfg)
    for k in TRACED_KNOBS:
        d["enhance"]["params"].pop(k)
    if not numbers:
        return config_hash("traced-group", case, d)
    return config_hash("traced-group", case, d, sorted(o.partition("=")[0] for o in numbers))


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


def _sculpt_kwargs(case: dict) -> dict:
    return dict(class_name=case["class"], edit=case["edit"], mask=case.get("mask"), mesh=case.get("mesh"),
                skeleton=case.get("skeleton"), background=case.get("background"),
                category=case.get("category", ""), console=Console(stderr=True, quiet=True))


def _enhance_group(case: dict, cfgs, run_dirs: List[Path], extras: List[dict], enhance_cache) -> List[dict]:
    """Runs equal up to the enhancement: its stages once, one ``enhance_photo_grid`` call, each run
    finished by ``sculpt`` with its image (``extras[i]``: run i's further ``sculpt`` arguments)."""
    kw = _sculpt_kwargs(case)
    first = sculpt(case["image"], cfg=dataclasses.replace(cfgs[0], stop_after="render"), run_dir=run_dirs[0],
                   **kw, **extras[0])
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
    for c, d, im, ex in zip(cfgs, run_dirs, images, extras):
        img = im.image if im.image.shape[:2] == tuple(size) else resize_image(im.image, tuple(size)[::-1])
        out.append(sculpt(case["image"], cfg=c, run_dir=d, enhanced=img, **kw, **ex).metrics)
    return out


def _edit_grid_renders(case: dict, cfgs, numbers, run_dirs: List[Path]) -> List:
    """The stages before the edit once (run 0), copied to the others; then every run's coarse
    render from one ``render_edit_grid`` call. Returns one single-view RenderResult per run."""
    from sculptjax.core import Skeleton
    from sculptjax.deform import load_edit_spec
    from sculptjax.io.meshes import load_mesh

    first = sculpt(case["image"], cfg=dataclasses.replace(cfgs[0], stop_after="inpaint"), run_dir=run_dirs[0],
                   edit_numbers=numbers[0], **_sculpt_kwargs(case))
    for d in run_dirs[1:]:
        d.mkdir(parents=True, exist_ok=True)
        _copy_stages(run_dirs[0], d, _BEFORE_EDIT)
    sk = Skeleton.load(case["skeleton"]) if case.get("skeleton") else None
    grid = render_edit_grid(load_edit_spec(case["edit"]), load_mesh(first.stages["reconstruct"].files["mesh"]),
                            numbers, first.camera, skeleton=sk, shading=cfgs[0].render.shading)
    import jax

    return [jax.tree_util.tree_map(lambda a: a[i], grid) for i in range(len(numbers))]


def sculpt_group(case: dict, overrides: Sequence[Sequence[str]], base: Optional[str], run_dirs,
                 enhance_cache=None) -> List[dict]:
    """Run the pipeline for runs differing only in traced knobs and edit numbers; their metrics, in order.

    ``case``: a case dict (``Case.to_dict()``); ``overrides[i]`` and ``run_dirs[i]``: run i's
    overrides on ``base`` (``edit.ops[i]...=v`` among them) and folder; ``enhance_cache``: see ``sculpt``.
    Raises ValueError when the runs are not one group.
    """
    splits = [split_edit_overrides(o) for o in overrides]
    cfgs = [load_pipeline_config(base, c) for c, _ in splits]
    numbers = [n for _, n in splits]
    keys = {_group_key(case, c, n) for c, n in zip(cfgs, numbers)}
    if len(keys) != 1 or None in keys:
        raise ValueError("sculpt_group: the runs differ in more than the traced knobs " + str(GROUPED_KEYS)
                         + " and the values of the same edit numbers")
    run_dirs = [Path(d) for d in run_dirs]
    if not any(numbers):
        return _enhance_group(case, cfgs, run_dirs, [{}] * len(cfgs), enhance_cache)
    renders = _edit_grid_renders(case, cfgs, numbers, run_dirs)
    extras = [{"edit_numbers": n, "rendered": r} for n, r in zip(numbers, renders)]
    if cfgs[0].enhance.method == "coarse" or (cfgs[0].stop_after is not None
                                              and STAGES.index(cfgs[0].stop_after) < STAGES.index("enhance")):
        kw = _sculpt_kwargs(case)
        return [sculpt(case["image"], cfg=c, run_dir=d, **kw, **ex).metrics for c, d, ex in zip(cfgs, run_dirs, extras)]
    out: List[Optional[dict]] = [None] * len(cfgs)
    for n in dict.fromkeys(numbers):  # runs with equal numbers: one enhancement grid
        idx = [i for i, m in enumerate(numbers) if m == n]
        metrics = _enhance_group(case, [cfgs[i] for i in idx], [run_dirs[i] for i in idx], [extras[i] for i in idx],
                                 enhance_cache)
        for i, m in zip(idx, metrics):
            out[i] = m
    return out
