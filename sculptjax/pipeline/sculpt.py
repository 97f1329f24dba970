"""The end-to-end pipeline: photo -> mask -> recentre -> reconstruct -> edit -> render -> inpaint
-> enhance -> evaluate, each a content-hashed stage in the run folder (``pipeline/stages.py``).

Cameras: the object is reconstructed in the recentred frame from the reference view
(``cfg.render``); ``recenter.photo_camera`` maps that camera back to the photo, so the edited
object is rendered straight into the photo's frame. A case that brings its own mesh (``mesh=``)
skips reconstruction and is taken to be seen by the reference camera in the photo's own frame.

A stage that needs model weights checks for them before it starts; when they are missing the
pipeline stops there with a MissingWeightsError naming the folders, after writing the manifest
and the contact sheet of everything computed so far.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Optional, Sequence

import numpy as np
from rich.console import Console

from sculptjax.config import config_to_dict
from sculptjax.errors import ConfigError, InputError, MissingWeightsError
from sculptjax.io.atomic import atomic_path, ensure_writable_dir
from sculptjax.io.images import load_image, load_mask, load_masked_image, save_image
from sculptjax.pipeline.config import (METHODS, PipelineConfig, resolve_stage_precisions, stage_precision,
                                       stage_precisions)
from sculptjax.pipeline.enhance_stage import enhance_params, enhance_weights, stage_enhance
from sculptjax.pipeline.inpaint_stage import inpaint_method, stage_inpaint
from sculptjax.pipeline.stages import StageResult, file_digest, run_stage

__all__ = ["STAGES", "SculptResult", "check_sculpt_inputs", "sculpt", "load_pipeline_config"]

STAGES = ("mask", "recenter", "reconstruct", "camera", "edit", "inpaint", "render", "enhance", "evaluate")
"""The stages in order; ``camera`` runs only with ``recenter.method=fit``."""


@dataclass
class SculptResult:
    run_dir: Path
    stages: Dict[str, StageResult] = field(default_factory=dict)
    stopped: Optional[str] = None  # the message of a stop for missing weights
    metrics: Dict[str, float] = field(default_factory=dict)
    files: Dict[str, str] = field(default_factory=dict)  # the files later stages read (image, mask, coarse, ...)
    precision: Dict[str, str] = field(default_factory=dict)  # the precision each network stage runs in
    camera: Optional[object] = None  # the Camera the render stage uses (set once the camera is known)


def load_pipeline_config(path=None, overrides: Sequence[str] = ()) -> PipelineConfig:
    from sculptjax.config import load_config

    cfg = load_config(PipelineConfig, path, overrides)
    if cfg.enhance.method not in METHODS:
        raise ConfigError(f"enhance.method={cfg.enhance.method!r} is not one of {list(METHODS)}")
    from sculptjax.pipeline.recenter import RECENTER_METHODS

    if cfg.recenter.method not in RECENTER_METHODS:
        raise ConfigError(f"recenter.method={cfg.recenter.method!r} is not one of {list(RECENTER_METHODS)}")
    from sculptjax.raster.fit_camera import DEFAULT_OFFSETS

    if not 1 <= cfg.recenter.fit_starts <= len(DEFAULT_OFFSETS):
        raise ConfigError(f"recenter.fit_starts={cfg.recenter.fit_starts} is not in 1..{len(DEFAULT_OFFSETS)}")
    if cfg.stop_after is not None and cfg.stop_after not in STAGES:
        raise ConfigError(f"stop_after={cfg.stop_after!r} is not one of {list(STAGES)}")
    resolve_stage_precisions(cfg)  # an unknown precision name fails here, before any stage
    return cfg


# ----------------------------------------------------------------------------------- stages
def _stage_mask(cfg, image, mask):
    def fn(d: Path):
        from sculptjax.pipeline.segment import object_mask

        rgb, alpha = load_image(image)
        m, how = object_mask(cfg.mask, rgb, given=load_mask(mask) if mask is not None else None, alpha=alpha)
        if m.shape != rgb.shape[:2]:
            raise InputError(f"mask is {m.shape[1]}x{m.shape[0]} but the image is {rgb.shape[1]}x{rgb.shape[0]}")
        m = (m > cfg.mask.threshold).astype(np.float32)
        if not m.any():
            raise InputError(f"the object mask of {image} is empty after thresholding at {cfg.mask.threshold}")
        return {"image": save_image(d / "input.png", rgb), "mask": save_image(d / "mask.png", m)}, \
            {"size": list(rgb.shape[:2]), "area": float(m.mean()), **how}
    return fn


def _mask_models(cfg) -> Optional[str]:
    """The SAM folder the mask stage would use (part of its hash: adding weights re-runs it)."""
    from sculptjax.pipeline.segment import find_sam

    if cfg.mask.method not in ("auto", "sam"):
        return None
    folder = find_sam(cfg.mask.weights)
    return None if folder is None else str(folder)


def _stage_recenter(cfg, mask_files):
    def fn(d: Path):
        from sculptjax.pipeline.recenter import apply_recenter, recenter_params

        rgb, _ = load_image(mask_files["image"])
        m = load_mask(mask_files["mask"])
        rec = recenter_params(m, cfg.recenter.min_area) if cfg.recenter.enabled else None
        if rec is None:
            img2, m2 = rgb, m
            info = {"shift": [0.0, 0.0], "scale": 1.0, "size": [rgb.shape[1], rgb.shape[0]]}
        else:
            img2, m2 = apply_recenter(rgb, m, rec)
            info = rec.to_dict()
        with atomic_path(d / "recenter.json") as tmp:
            tmp.write_text(json.dumps(info))
        return {"object": save_image(d / "object.png", img2, mask=m2), "recenter": d / "recenter.json"}, info
    return fn


def _stage_reconstruct(cfg, case_mesh, recenter_files):
    def fn(d: Path):
        if case_mesh is not None:
            return {"mesh": case_mesh}, {"source": "given"}
        from sculptjax.config import load_config
        from sculptjax.extract import Field, export_mesh, extract_textured_mesh
        from sculptjax.nerf.config import ReconstructConfig
        from sculptjax.nerf.field import make_field_fn
        from sculptjax.nerf.train import train_guided
        from sculptjax.nerf.zero123 import load_zero123_guidance

        rcfg = load_config(ReconstructConfig, cfg.reconstruct.config, cfg.reconstruct.overrides).validate()
        rgb, m = load_masked_image(recenter_files["object"])
        r = rcfg.reference
        guidance = load_zero123_guidance(cfg.reconstruct.guidance, rgb, m, elevation=r.elevation,
                                         azimuth=r.azimuth, distance=r.distance,
                                         guidance_scale=rcfg.guidance.guidance_scale, sds=rcfg.guidance.sds_config(),
                                         precision=stage_precision(cfg, "reconstruct"))
        state, history = train_guided(rcfg, rgb, m, guidance, out_dir=d, resume=True, devices=cfg.devices)
        from sculptjax.pipeline.logging import write_losses

        write_losses(d, "reconstruct", history)
        fcfg = rcfg.field.field_config()
        bound = np.array([[-fcfg.radius] * 3, [fcfg.radius] * 3], np.float32)
        field_ = Field(make_field_fn(fcfg), state.params, bound)
        files = export_mesh(extract_textured_mesh(field_).mesh, d / "mesh", name="reconstruction")
        glb = next(v for v in files.values() if str(v).endswith(".glb"))
        return {"mesh": glb}, {"source": "reconstructed", "steps": int(state.step)}
    return fn


def _reference_camera(cfg, size):
    from sculptjax.core import Camera

    r = cfg.render
    return Camera.from_spherical(r.elevation, r.azimuth, r.distance, r.fovy, width=size)


def _photo_camera(cfg, mask_summary, recenter_summary, given_mesh: bool):
    from sculptjax.pipeline.recenter import Recenter, photo_camera

    H, W = mask_summary["size"]
    if H != W:
        raise InputError(f"the photo is {W}x{H}; the reference view is square: crop or pad the photo first")
    ref = _reference_camera(cfg, W)
    if given_mesh:
        return ref
    rec = Recenter(tuple(recenter_summary["shift"]), float(recenter_summary["scale"]), tuple(recenter_summary["size"]))
    return photo_camera(ref, rec)


def _stage_camera(cfg, init, mesh_path, mask_path):
    """recenter.method=fit: ``init`` fitted to the photo's mask by the mesh's silhouette."""
    def fn(d: Path):
        from sculptjax.io.meshes import load_mesh
        from sculptjax.pipeline.recenter import camera_to_dict, fit_photo_camera

        r = cfg.recenter
        cam, summary = fit_photo_camera(load_mesh(mesh_path), load_mask(mask_path), init, fit_fovy=r.fit_fovy,
                                        size=r.fit_size, steps=r.fit_steps, starts=r.fit_starts)
        with atomic_path(d / "camera.json") as tmp:
            tmp.write_text(json.dumps({"camera": camera_to_dict(cam), **summary}, indent=1))
        return {"camera": d / "camera.json"}, summary
    return fn


def _stage_edit(edit, skeleton, mesh_path, numbers=()):
    """numbers: ``edit.ops[i]...=v`` overrides of the spec's numbers (``pipeline/edit_axes.py``)."""
    def fn(d: Path):
        from sculptjax.core import Skeleton
        from sculptjax.deform import apply_edits, load_edit_spec
        from sculptjax.io.meshes import load_mesh, save_mesh

        spec = load_edit_spec(edit)
        sk = Skeleton.load(skeleton) if skeleton is not None else None
        if numbers:
            from sculptjax.pipeline.edit_axes import edited_mesh

            mesh, log = edited_mesh(spec, load_mesh(mesh_path), numbers, skeleton=sk)
            info = {"ops": len(spec.ops), "numbers": list(numbers)}
        else:
            res = apply_edits(spec, load_mesh(mesh_path), skeleton=sk)
            mesh, log, info = res.mesh, res.log, {"ops": len(spec.ops), "objects": len(res.objects)}
        with atomic_path(d / "edit_log.txt") as tmp:
            tmp.write_text("\n".join(log) + "\n")
        return {"mesh": save_mesh(mesh, d / "edited.glb"), "log": d / "edit_log.txt"}, info
    return fn


def _stage_render(cfg, camera, mesh_path, bg_path, given=None):
    """given: this render, computed by the caller (a vmapped grid of edit numbers, ``pipeline.group``)."""
    def fn(d: Path):
        import jax.numpy as jnp

        from sculptjax.core import Scene, SceneObject
        from sculptjax.io.meshes import load_mesh
        from sculptjax.raster import render, write_render_outputs

        bg, _ = load_image(bg_path)
        if given is not None:
            res = given
        else:
            mesh = load_mesh(mesh_path)
            scene = Scene.create([SceneObject(mesh, jnp.eye(4, dtype=jnp.float32), "edited")], camera)
            res = render(scene, shading=cfg.render.shading)
        files = write_render_outputs(res, d)
        a = np.asarray(res.mask)[..., None]
        coarse = np.asarray(res.rgb) * a + bg * (1 - a)
        files["coarse"] = str(save_image(d / "coarse.png", coarse))
        return files, {"coverage": float(np.asarray(res.mask).mean())}
    return fn


def _stage_evaluate(cfg, case, files):
    def fn(d: Path):
        from sculptjax.metrics import evaluate

        e = cfg.evaluate
        rows = evaluate([{"input": files["image"], "coarse": files["coarse"], "enhanced": files["enhanced"],
                          "category": case.get("category", ""), "method": cfg.enhance.method}],
                        dino=e.dino, clip=e.clip, midas=e.midas, depth_scaling=e.depth_scaling,
                        precision=e.precision)
        metrics = {k: float(rows[0][k]) for k in ("dino", "clip_i", "d_rmse") if k in rows[0]}
        with atomic_path(d / "metrics.json") as tmp:
            tmp.write_text(json.dumps(metrics, indent=1))
        return {"metrics": d / "metrics.json"}, metrics
    return fn


def _check_metric_weights(cfg):
    from sculptjax.io.weights import resolve_model_dir

    missing = []
    for name, repo in (("dino", cfg.evaluate.dino), ("clip", cfg.evaluate.clip), ("midas", cfg.evaluate.midas)):
        try:
            resolve_model_dir(repo)
        except MissingWeightsError:
            missing.append(f"evaluate.{name}={repo}")
    if missing:
        raise MissingWeightsError("the evaluation needs model folders that are not on this machine: "
                                  + ", ".join(missing) + " (a local folder or a repo id in the local Hugging Face "
                                  "cache; set evaluate.enabled=false to skip the metrics)")


# ----------------------------------------------------------------------------------- driver
def check_sculpt_inputs(image, edit, *, mask=None, mesh=None, skeleton=None, background=None,
                        category: str = "") -> None:
    """Read every input of a run once, before any stage: a bad file fails the run at once."""
    from sculptjax.core import Skeleton
    from sculptjax.deform import load_edit_spec
    from sculptjax.io.meshes import load_mesh
    from sculptjax.metrics.tables import CATEGORIES, normalize_category

    for what, p in (("image", image), ("edit spec", edit), ("mask", mask), ("mesh", mesh),
                    ("skeleton", skeleton), ("background", background)):
        if p is not None and not Path(p).is_file():
            raise InputError(f"{what} file {p} does not exist")
    if category and normalize_category(category) not in CATEGORIES:
        raise ConfigError(f"category {category!r} is not one of {list(CATEGORIES)}")
    load_image(image)
    if mask is not None:
        load_mask(mask)
    if background is not None:
        load_image(background)
    load_edit_spec(edit)
    if skeleton is not None:
        Skeleton.load(skeleton)
    if mesh is not None:
        load_mesh(mesh)


def sculpt(image, *, class_name: str, edit, cfg: PipelineConfig, run_dir, mask=None, mesh=None,
           skeleton=None, background=None, category: str = "", console: Console | None = None,
           enhanced: Optional[np.ndarray] = None, enhance_cache=None, edit_numbers: Sequence[str] = (),
           rendered=None, memory_plan: str = "auto") -> SculptResult:
    """Run the pipeline on one photo into ``run_dir``; cached stages are skipped.

    ``enhanced`` (H, W, 3), when given, is what the enhance stage writes instead of running the
    models: the sweep runner computes it for a group of runs in one vmapped call
    (``pipeline.group``); it must be what ``cfg`` would produce, as the stage's hash says so.
    ``enhance_cache`` (an ``EnhanceCache``), when given, keeps the enhancement's loaded models and
    compiled program for the caller's next runs (another tau, photo or seed: no reload, no recompile).
    ``edit_numbers``: ``edit.ops[i]...=v`` overrides of the edit spec's numbers
    (``pipeline/edit_axes.py``); ``rendered``, when given, is the render stage's RenderResult,
    computed by the caller for this run's edit (``pipeline.group``: one vmapped call for a grid).
    ``memory_plan`` ('auto' | 'on' | 'off'): show the planned peak memory of the run's stages
    before the first one (``pipeline.run_plan``; 'auto' where the device reports its memory).
    Raises MissingWeightsError when a stage's weights are missing (after writing what was done).
    """
    from sculptjax.pipeline.run_plan import run_plan_groups, show_memory_plan

    console = console or Console(stderr=True)
    check_sculpt_inputs(image, edit, mask=mask, mesh=mesh, skeleton=skeleton, background=background,
                        category=category)
    if edit_numbers:
        from sculptjax.deform import load_edit_spec
        from sculptjax.pipeline import edit_axes

        edit_axes.edit_numbers(load_edit_spec(edit), edit_numbers)  # a bad path fails before any stage
    run_dir = ensure_writable_dir(run_dir)
    console.print(f"sculpt -> {run_dir}")
    cfg = resolve_stage_precisions(cfg)  # resolved names: part of each stage's hash and the manifest
    groups = run_plan_groups(cfg, mesh_given=mesh is not None) if enhanced is None else []
    show_memory_plan(cfg, console, run_dir, groups=groups, when=memory_plan)
    case, out = {"class": class_name, "category": category}, SculptResult(Path(run_dir))
    out.precision = stage_precisions(cfg)
    run = _Run(cfg, config_to_dict(cfg), case, out, console,
               dict(image=image, mask=mask, mesh=mesh, edit=edit, skeleton=skeleton, background=background))
    try:
        return _run_stages(run, enhanced, enhance_cache, tuple(edit_numbers), rendered)
    except MissingWeightsError as e:
        out.stopped = " ".join(str(e).split())
        raise
    finally:
        _write_manifest(out, out.files)
        _write_logs(out, case, cfg)
        _contact_sheet(out, out.files)


@dataclass
class _Run:
    """One run's config (and its dict ``c``), case, result, console and input files."""

    cfg: PipelineConfig
    c: dict
    case: dict
    out: SculptResult
    console: Console
    inputs: dict

    def stage(self, name, inputs, fn) -> StageResult:
        res = run_stage(self.out.run_dir, name, inputs, fn)
        self.out.stages[name] = res
        self.console.print(f"  {name:12s} {'ran' if res.ran else 'cached'}")
        return res

    def done(self, name) -> bool:
        return self.cfg.stop_after == name


def _run_stages(run: _Run, enhanced, enhance_cache, edit_numbers: tuple, rendered) -> SculptResult:
    """The stages in order, each skipped when cached; stops after ``cfg.stop_after``."""
    cfg, c, case, out, files, stage = run.cfg, run.c, run.case, run.out, run.out.files, run.stage
    image, mask, mesh, edit, skeleton, background = (run.inputs[k] for k in ("image", "mask", "mesh", "edit",
                                                                             "skeleton", "background"))
    done = run.done
    m = stage("mask", {"image": file_digest(image), "mask": file_digest(mask) if mask else None,
                       "cfg": c["mask"], "sam": _mask_models(cfg)}, _stage_mask(cfg, image, mask))
    files.update(m.files)
    if done("mask"):
        return out
    crop = {k: c["recenter"][k] for k in ("enabled", "min_area")}  # the crop alone: method=fit reuses it
    rc = stage("recenter", {"up": m.digest, "cfg": crop}, _stage_recenter(cfg, m.files))
    if done("recenter"):
        return out
    rec = stage("reconstruct", {"up": rc.digest, "mesh": file_digest(mesh) if mesh else None,
                                "cfg": None if mesh else c["reconstruct"]},
                _stage_reconstruct(cfg, str(mesh) if mesh else None, rc.files))
    if done("reconstruct"):
        return out
    cam = _photo_camera(cfg, m.summary, rc.summary, mesh is not None)
    fitted = None
    if cfg.recenter.method == "fit":
        fitted = stage("camera", {"mesh": file_digest(rec.files["mesh"]), "up": rc.digest, "photo": m.digest,
                                  "cfg": c["recenter"], "render": c["render"]},
                       _stage_camera(cfg, cam, rec.files["mesh"], m.files["mask"]))
        from sculptjax.pipeline.recenter import camera_from_dict

        cam = camera_from_dict(json.loads(Path(fitted.files["camera"]).read_text())["camera"])
    out.camera = cam
    if done("camera"):
        return out
    ed_in = {"mesh": file_digest(rec.files["mesh"]), "edit": file_digest(edit),
             "skeleton": file_digest(skeleton) if skeleton else None}
    if edit_numbers:
        ed_in["numbers"] = list(edit_numbers)
    ed = stage("edit", ed_in, _stage_edit(edit, skeleton, rec.files["mesh"], tuple(edit_numbers)))
    if done("edit"):
        return out
    fill, fill_dir = ("given", None) if background else inpaint_method(cfg)  # stop before missing weights
    inp = stage("inpaint", {"up": m.digest, "bg": file_digest(background) if background else None,
                            "cfg": c["inpaint"], "method": fill, "weights": str(fill_dir) if fill_dir else None},
                stage_inpaint(cfg, background, m.files, fill, fill_dir))
    files.update(inp.files)
    if done("inpaint"):
        return out
    rd_in = {"mesh": file_digest(ed.files["mesh"]), "bg": inp.digest, "up": rc.digest, "cfg": c["render"]}
    if fitted is not None:
        rd_in["camera"] = fitted.digest
    rd = stage("render", rd_in, _stage_render(cfg, cam, ed.files["mesh"], inp.files["background"], rendered))
    files.update({k: v for k, v in rd.files.items() if k != "mask"})
    files["render_mask"] = rd.files["mask"]
    if done("render"):
        return out
    if cfg.enhance.method != "coarse" and enhanced is None:
        enhance_weights(cfg, enhance_params(cfg, case))  # stop *before* the stage
    en = stage("enhance", {"render": rd.digest, "photo": m.digest, "case": case, "cfg": c["enhance"]},
               stage_enhance(cfg, case, files, enhanced, enhance_cache))
    files.update(en.files)
    if done("enhance") or not cfg.evaluate.enabled:
        return out
    _check_metric_weights(cfg)
    ev = stage("evaluate", {"enhanced": file_digest(en.files["enhanced"]), "coarse": file_digest(files["coarse"]),
                            "case": case, "cfg": c["evaluate"], "method": cfg.enhance.method},
               _stage_evaluate(cfg, case, files))
    out.metrics = dict(ev.summary)
    return out


def _write_manifest(out: SculptResult, files: Dict[str, str]) -> None:
    man = {"stages": {k: {"ran": v.ran, "digest": v.digest, "files": v.files, "summary": v.summary}
                      for k, v in out.stages.items()},
           "stopped": out.stopped, "metrics": out.metrics, "precision": out.precision}
    with atomic_path(out.run_dir / "manifest.json") as tmp:
        tmp.write_text(json.dumps(man, indent=1, default=str))


def _write_logs(out: SculptResult, case: dict, cfg: PipelineConfig) -> None:
    """stages.csv (stage, ran, seconds) and metrics.csv in the run folder; TensorBoard scalars too."""
    from sculptjax.pipeline.logging import write_csv, write_scalars_tensorboard

    rows = []
    for name, st in out.stages.items():
        rec = Path(out.run_dir) / name / "stage.json"
        secs = json.loads(rec.read_text()).get("seconds") if rec.is_file() else None
        rows.append({"stage": name, "ran": st.ran, "digest": st.digest, "seconds": secs})
    write_csv(out.run_dir / "stages.csv", rows, ["stage", "ran", "digest", "seconds"])
    if out.metrics:
        write_csv(out.run_dir / "metrics.csv", [{"category": case.get("category", ""), "method": cfg.enhance.method,
                                                 **out.metrics}])
        write_scalars_tensorboard(out.run_dir / "tensorboard" / "metrics",
                                  {f"metrics/{k}": [v] for k, v in out.metrics.items()})


def _contact_sheet(out: SculptResult, files: Dict[str, str]) -> None:
    """input | mask | coarse | depth | enhanced, of what exists, as sheet.png."""
    from sculptjax.io.depth import load_depth_exr

    tiles = []
    for key in ("image", "mask", "coarse", "depth", "enhanced"):
        p = files.get(key)
        if p is None or not Path(p).is_file():
            continue
        if key == "depth":
            dd = load_depth_exr(p)
            hit = dd > 0
            t = np.zeros_like(dd)
            if hit.any():
                lo, hi = dd[hit].min(), dd[hit].max()
                t[hit] = 1.0 - (dd[hit] - lo) / max(hi - lo, 1e-6) * 0.8
            img = np.repeat(t[..., None], 3, -1)
        else:
            img = load_image(p)[0]
        tiles.append(img)
    if not tiles:
        return
    H = min(t.shape[0] for t in tiles)
    tiles = [t[:H, : t.shape[1]] for t in tiles]
    sheet = np.concatenate([np.pad(t, ((4, 4), (4, 4), (0, 0)), constant_values=1.0) for t in tiles], 1)
    save_image(out.run_dir / "sheet.png", sheet)
