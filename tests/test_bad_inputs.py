"""Bad inputs through every subcommand and the loaders: exit status 2, one stderr line without a
traceback that names the offending file, key or value, and nothing written under --out.

The CLI runs in-process (``sculptjax.cli.main``); every case fails before any model or render,
so the table costs seconds. The loaders are called directly and their message is checked the way
the CLI prints it.
"""

import json
import shlex
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sculptjax.cli import main
from sculptjax.errors import ConfigError, InputError, MissingWeightsError, SculptError, WeightsError

_TETRA = "v 0 0 0\nv 0.5 0 0\nv 0 0.5 0\nv 0 0 0.5\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
_SPEC_OK = "edits:\n  - {op: rotate, degrees: 10}\n"
_SKELETON_OK = {"names": ["root", "tip"], "parents": [-1, 0],
                "rest_transforms": [np.eye(4).tolist(), np.eye(4).tolist()]}


def _png_claiming(width: int, height: int) -> bytes:
    """A PNG whose header claims width x height (RGB, 8 bit) with one tiny IDAT chunk."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0")) + chunk(b"IEND", b"")


FILES = {
    "mesh.obj": _TETRA,
    "flat.obj": "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n",
    "nanmesh.obj": _TETRA.replace("v 0.5 0 0", "v nan 0 0"),
    "badidx.obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n",
    "garbage.obj": "hello, this is not a mesh\n",
    "mesh.fbx": "not really fbx\n",
    "spec.yaml": _SPEC_OK,
    "empty.yaml": "",
    "noedits.yaml": "edits: []\n",
    "intkey.yaml": "123: 4\nedits:\n  - {op: rotate, degrees: 10}\n",
    "dupkey.yaml": "edits:\n  - {op: rotate, degrees: 42, degrees: 90}\n",
    "cam0.yaml": "camera:\n  distance: 0\nedits:\n  - {op: rotate, degrees: 10}\n",
    "cam180.yaml": "camera:\n  elevation: 5\n  fovy: 180\nedits:\n  - {op: rotate, degrees: 10}\n",
    "badop.yaml": "edits:\n  - {op: twirl, degrees: 10}\n",
    "badyaml.yaml": "edits: [\n",
    "nanop.yaml": "edits:\n  - {op: rotate, degrees: .nan}\n",
    "pose.yaml": "edits:\n  - {op: pose, joint: tip, rotate_deg: [0, 0, 10]}\n",
    "skel_list.json": json.dumps([1, 2]),
    "skel_parent_str.json": json.dumps(dict(_SKELETON_OK, parents=[-1, "root"])),
    "skel_names_str.json": json.dumps(dict(_SKELETON_OK, names="rt")),
    "skel_nokey.json": json.dumps({"names": ["a"], "parents": [-1]}),
    "skel_bad.json": "{not json",
    "text.png": "this is text, not an image\n",
    "sweep_cases_empty.yaml": "cases: []\n",
    "sweep_overrides_str.yaml": "overrides: enhance.params.tau_f=0.3\n",
    "sweep_bad_grid.yaml": "grid:\n  bogus.key: [1, 2]\n",
    "sweep_badyaml.yaml": "grid: [\n",
    "sweep_unknown.yaml": "gird: {}\n",
    "sweep_ok.yaml": "name: ok\n",
    "sweep_nomanifest.yaml": "cases: nowhere.csv\n",
    "sweep_runs_str.yaml": "runs:\n  - {method: a, overrides: enhance.method=coarse}\n",
}

# (id, argv with {d} = the folder of FILES and {out} = a fresh output path, what stderr must name)
CLI_CASES = [
    # argparse: one line, not the usage block
    ("no-command-args", "render", "required"),
    ("bogus-command", "bogus", "bogus"),
    ("render-distance-nan", "render {d}/mesh.obj --out {out} --distance nan", "--distance"),
    ("render-distance-0", "render {d}/mesh.obj --out {out} --distance 0", "--distance"),
    ("render-distance-neg", "render {d}/mesh.obj --out {out} --distance -1", "--distance"),
    ("render-fovy-180", "render {d}/mesh.obj --out {out} --fovy 180", "--fovy"),
    ("render-fovy-inf", "render {d}/mesh.obj --out {out} --fovy inf", "--fovy"),
    ("render-elevation-nan", "render {d}/mesh.obj --out {out} --elevation nan", "--elevation"),
    ("render-azimuth-inf", "render {d}/mesh.obj --out {out} --azimuth inf", "--azimuth"),
    ("render-background-nan", "render {d}/mesh.obj --out {out} --background nan 0 0", "--background"),
    ("render-background-2", "render {d}/mesh.obj --out {out} --background 2 0 0", "--background"),
    ("render-size-0", "render {d}/mesh.obj --out {out} --size 0", "--size"),
    ("render-size-text", "render {d}/mesh.obj --out {out} --size big", "--size"),
    ("render-shading", "render {d}/mesh.obj --out {out} --shading glossy", "--shading"),
    ("edit-background-inf", "edit {d}/mesh.obj {d}/spec.yaml --out {out} --background 0 inf 0", "--background"),
    ("edit-size-neg", "edit {d}/mesh.obj {d}/spec.yaml --out {out} --size -4", "--size"),
    ("enhance-azimuth-nan", "enhance --input {d}/img.png --coarse {d}/img.png --depth {d}/img.png "
                            "--mask {d}/img.png --class dog --out {out} --azimuth nan", "--azimuth"),
    ("eval-depth-scaling", "eval --manifest {d}/manifest.csv --out {out} --depth-scaling log", "--depth-scaling"),
    ("demo-size-text", "demo --out {out} --size big", "--size"),
    ("sweep-executor", "sweep {d}/sweep_bad_grid.yaml --executor slurm", "--executor"),
    # render inputs
    ("render-missing-mesh", "render {d}/nothing.obj --out {out}", "nothing.obj"),
    ("render-garbage-mesh", "render {d}/garbage.obj --out {out}", "garbage.obj"),
    ("render-fbx", "render {d}/mesh.fbx --out {out}", ".fbx"),
    ("render-zero-area", "render {d}/flat.obj --out {out}", "flat.obj"),
    ("render-nan-vertex", "render {d}/nanmesh.obj --out {out}", "nanmesh.obj"),
    ("render-bad-index", "render {d}/badidx.obj --out {out}", "badidx.obj"),
    ("render-out-is-file", "render {d}/mesh.obj --out {d}/spec.yaml", "spec.yaml"),
    # edit specs and skeletons
    ("edit-missing-spec", "edit {d}/mesh.obj {d}/nothing.yaml --out {out}", "nothing.yaml"),
    ("edit-empty-spec", "edit {d}/mesh.obj {d}/empty.yaml --out {out}", "empty.yaml:1"),
    ("edit-no-edits", "edit {d}/mesh.obj {d}/noedits.yaml --out {out}", "noedits.yaml:1"),
    ("edit-int-key", "edit {d}/mesh.obj {d}/intkey.yaml --out {out}", "intkey.yaml:1: key '123'"),
    ("edit-dup-key", "edit {d}/mesh.obj {d}/dupkey.yaml --out {out}", "dupkey.yaml:2: key 'degrees'"),
    ("edit-cam-distance-0", "edit {d}/mesh.obj {d}/cam0.yaml --out {out}", "cam0.yaml:2: camera distance"),
    ("edit-cam-fovy-180", "edit {d}/mesh.obj {d}/cam180.yaml --out {out}", "cam180.yaml:3: camera fovy"),
    ("edit-unknown-op", "edit {d}/mesh.obj {d}/badop.yaml --out {out}", "twirl"),
    ("edit-invalid-yaml", "edit {d}/mesh.obj {d}/badyaml.yaml --out {out}", "badyaml.yaml"),
    ("edit-nan-op", "edit {d}/mesh.obj {d}/nanop.yaml --out {out}", "nanop.yaml:2"),
    ("edit-pose-no-skeleton", "edit {d}/mesh.obj {d}/pose.yaml --out {out}", "pose.yaml:2"),
    ("edit-missing-mesh", "edit {d}/nothing.obj {d}/spec.yaml --out {out}", "nothing.obj"),
    ("edit-zero-area", "edit {d}/flat.obj {d}/spec.yaml --out {out}", "flat.obj"),
    ("edit-skeleton-list", "edit {d}/mesh.obj {d}/spec.yaml --out {out} --skeleton {d}/skel_list.json",
     "skel_list.json"),
    ("edit-skeleton-parent-str", "edit {d}/mesh.obj {d}/spec.yaml --out {out} --skeleton {d}/skel_parent_str.json",
     "skel_parent_str.json: parents"),
    ("edit-skeleton-names-str", "edit {d}/mesh.obj {d}/spec.yaml --out {out} --skeleton {d}/skel_names_str.json",
     "skel_names_str.json: names"),
    ("edit-skeleton-no-key", "edit {d}/mesh.obj {d}/spec.yaml --out {out} --skeleton {d}/skel_nokey.json",
     "rest_transforms"),
    ("edit-skeleton-bad-json", "edit {d}/mesh.obj {d}/spec.yaml --out {out} --skeleton {d}/skel_bad.json",
     "skel_bad.json"),
    ("edit-skeleton-missing", "edit {d}/mesh.obj {d}/spec.yaml --out {out} --skeleton {d}/nothing.json",
     "nothing.json"),
    # extract: options checked before any work
    ("extract-format-fbx", "extract {d}/mesh.obj --out {out} --formats obj,fbx", "fbx"),
    ("extract-name-dotdot", "extract {d}/mesh.obj --out {out} --name ../x", "../x"),
    ("extract-no-format", "extract {d}/mesh.obj --out {out} --formats ,", "format"),
    ("extract-missing-source", "extract {d}/nothing.obj --out {out}", "nothing.obj"),
    ("extract-unknown-key", "extract {d}/mesh.obj --out {out} --set isosurface.bogus=1", "bogus"),
    ("extract-malformed-override", "extract {d}/mesh.obj notakeyvalue --out {out}", "notakeyvalue"),
    ("extract-nan-option", "extract {d}/mesh.obj --out {out} --set chart.max_chart_area=nan", "max_chart_area"),
    ("extract-config-missing", "extract {d}/mesh.obj --out {out} --config {d}/nothing.yaml", "nothing.yaml"),
    # sculpt: every input read before the first stage
    ("sculpt-category", "sculpt --image {d}/img.png --class dog --edit {d}/spec.yaml --out {out} "
                        "--category bogus", "bogus"),
    ("sculpt-text-image", "sculpt --image {d}/text.png --class dog --edit {d}/spec.yaml --out {out}", "text.png"),
    ("sculpt-bomb-image", "sculpt --image {d}/bomb.png --class dog --edit {d}/spec.yaml --out {out}", "bomb.png"),
    ("sculpt-unknown-op", "sculpt --image {d}/img.png --class dog --edit {d}/badop.yaml --out {out}", "twirl"),
    ("sculpt-missing-image", "sculpt --image {d}/nothing.png --class dog --edit {d}/spec.yaml --out {out}",
     "nothing.png"),
    ("sculpt-missing-mask", "sculpt --image {d}/img.png --mask {d}/nomask.png --class dog --edit {d}/spec.yaml "
                            "--out {out}", "nomask.png"),
    ("sculpt-nan-override", "sculpt --image {d}/img.png --class dog --edit {d}/spec.yaml --out {out} "
                            "enhance.params.tau_f=nan", "tau_f"),
    ("sculpt-unknown-key", "sculpt --image {d}/img.png --class dog --edit {d}/spec.yaml --out {out} "
                           "bogus.key=1", "bogus"),
    ("sculpt-zero-area-mesh", "sculpt --image {d}/img.png --class dog --edit {d}/spec.yaml --out {out} "
                              "--mesh {d}/flat.obj", "flat.obj"),
    ("sculpt-skeleton-type", "sculpt --image {d}/img.png --class dog --edit {d}/spec.yaml --out {out} "
                             "--skeleton {d}/skel_parent_str.json", "skel_parent_str.json"),
    # sweep: the spec and the run configs checked before any case is written
    ("sweep-cases-empty", "sweep {d}/sweep_cases_empty.yaml --run-root {out}", "'cases'"),
    ("sweep-overrides-str", "sweep {d}/sweep_overrides_str.yaml --run-root {out}", "'overrides'"),
    ("sweep-run-overrides-str", "sweep {d}/sweep_runs_str.yaml --run-root {out}", "'overrides'"),
    ("sweep-bad-grid-key", "sweep {d}/sweep_bad_grid.yaml --run-root {out}", "bogus"),
    ("sweep-bad-cli-override", "sweep {d}/sweep_ok.yaml --run-root {out} bogus.key=1", "bogus"),
    ("sweep-nan-cli-override", "sweep {d}/sweep_ok.yaml --run-root {out} enhance.params.tau_f=inf", "tau_f"),
    ("sweep-unknown-key", "sweep {d}/sweep_unknown.yaml --run-root {out}", "gird"),
    ("sweep-invalid-yaml", "sweep {d}/sweep_badyaml.yaml --run-root {out}", "sweep_badyaml.yaml"),
    ("sweep-missing-manifest", "sweep {d}/sweep_nomanifest.yaml --run-root {out}", "nowhere.csv"),
    ("sweep-missing-file", "sweep {d}/nothing.yaml --run-root {out}", "nothing.yaml"),
    # eval
    ("eval-missing-manifest", "eval --manifest {d}/nothing.csv --out {out}", "nothing.csv"),
    ("eval-unknown-metric", "eval --manifest {d}/manifest.csv --out {out} --metrics dino,fid", "fid"),
    ("eval-batch-size-0", "eval --manifest {d}/manifest.csv --out {out} --batch-size 0", "--batch-size"),
    # enhance
    ("enhance-ablation", "enhance --input {d}/img.png --coarse {d}/img.png --depth {d}/img.png --mask {d}/img.png "
                         "--class dog --out {out} --ablation magic", "magic"),
    ("enhance-missing-input", "enhance --input {d}/nothing.png --coarse {d}/img.png --depth {d}/img.png "
                              "--mask {d}/img.png --class dog --out {out}", "nothing.png"),
    ("enhance-text-coarse", "enhance --input {d}/img.png --coarse {d}/text.png --depth {d}/img.png "
                            "--mask {d}/img.png --class dog --out {out}", "text.png"),
    ("enhance-nan-override", "enhance --input {d}/img.png --coarse {d}/img.png --depth {d}/img.png "
                             "--mask {d}/img.png --class dog --out {out} tau_f=nan", "tau_f"),
    ("enhance-dreambooth-no-lora", "enhance --input {d}/img.png --coarse {d}/img.png --depth {d}/img.png "
                                   "--mask {d}/img.png --class dog --out {out} --ablation dreambooth", "LoRA"),
    # reconstruct
    ("reconstruct-no-alpha", "reconstruct {d}/rgb.png --out {out}", "rgb.png"),
    ("reconstruct-missing-image", "reconstruct {d}/nothing.png --out {out}", "nothing.png"),
    ("reconstruct-unknown-key", "reconstruct {d}/img.png bogus=1 --out {out}", "bogus"),
    # demo
    ("demo-size-small", "demo --out {out} --size 5", "--size"),
    ("demo-unknown-stage", "demo --out {out} --stages rendr", "rendr"),
    # rig
    ("rig-missing-mesh", "rig {d}/nothing.obj --out {out}.json", "nothing.obj"),
    ("rig-template", "rig {d}/mesh.obj --out {out}.json --template dog", "--template"),
    ("rig-zero-area", "rig {d}/flat.obj --out {out}.json", "flat.obj"),
    ("rig-out-not-json", "rig {d}/mesh.obj --out {out}", ".json"),
    # segment
    ("segment-missing-image", "segment {d}/nothing.png --out {out}", "nothing.png"),
    ("segment-text-image", "segment {d}/text.png --out {out}", "text.png"),
    ("segment-point-one-number", "segment {d}/img.png --point 3 --out {out}", "--point"),
    ("segment-box-text", "segment {d}/img.png --box a,b,c,d --out {out}", "--box"),
    # editor: checked before the server starts
    ("editor-missing-mesh", "editor {d}/nothing.obj --out {out}", "nothing.obj"),
    ("editor-zero-area", "editor {d}/flat.obj --out {out}", "flat.obj"),
    ("editor-missing-edit", "editor {d}/mesh.obj --edit {d}/nothing.yaml --out {out}", "nothing.yaml"),
    ("editor-port", "editor {d}/mesh.obj --port 70000 --out {out}", "--port"),
    # plan: refused before anything is compiled
    ("plan-size-not-64", "plan --size 100 --stages metrics --json {out}/plan.json", "multiple of 64"),
    ("plan-size-nan", "plan --size nan --stages metrics --json {out}/plan.json", "--size"),
    ("plan-grid-zero", "plan --grid 0 --stages enhance --json {out}/plan.json", "--grid"),
    ("plan-config-missing", "plan --config {d}/nothing.yaml --stages metrics --json {out}/plan.json", "nothing.yaml"),
    ("plan-unknown-key", "plan --stages metrics --json {out}/plan.json bogus.key=1", "bogus"),
    ("plan-json-under-a-file", "plan --stages metrics --json {d}/spec.yaml/plan.json", "spec.yaml"),
    ("plan-json-is-a-folder", "plan --stages metrics --json {d}", "folder"),
]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad_inputs")
    for name, text in FILES.items():
        (d / name).write_text(text)
    (d / "skel_ok.json").write_text(json.dumps(_SKELETON_OK))
    yy, xx = np.mgrid[:32, :32]
    alpha = (((yy - 16) ** 2 + (xx - 16) ** 2) < 100).astype(np.uint8) * 255
    rgba = np.dstack([np.full((32, 32, 3), 128, np.uint8), alpha])
    Image.fromarray(rgba, "RGBA").save(d / "img.png")
    Image.fromarray(rgba[..., :3], "RGB").save(d / "rgb.png")
    (d / "bomb.png").write_bytes(_png_claiming(30000, 30000))
    (d / "manifest.csv").write_text(f"input,coarse,enhanced,category,method\n{d}/img.png,{d}/img.png,"
                                    f"{d}/img.png,pose,ours\n")
    return d


def run_cli(argv, capsys):
    """(exit status, stdout, stderr) of ``sculptjax ARGV`` run in-process."""
    capsys.readouterr()
    try:
        rc = main(argv)
    except SystemExit as e:
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


def files_under(p: Path):
    return [q for q in p.rglob("*") if q.is_file()] if p.exists() else []


@pytest.mark.parametrize("case", CLI_CASES, ids=[c[0] for c in CLI_CASES])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(case, files, tmp_path, capsys):
    _, template, expected = case
    out = tmp_path / "out"
    argv = [a.format(d=files, out=out) for a in shlex.split(template)]
    before = sorted(p.name for p in files.iterdir())
    rc, _, err = run_cli(argv, capsys)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, err
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert expected in lines[0], lines[0]
    assert not out.exists(), files_under(out)
    assert [p.name for p in tmp_path.iterdir()] == [], "nothing beside --out either"
    assert sorted(p.name for p in files.iterdir()) == before


def test_the_table_covers_every_subcommand():
    from sculptjax.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    covered = {shlex.split(t)[0] for _, t, _ in CLI_CASES}
    assert set(sub.choices) - {"info"} <= covered
    assert len(CLI_CASES) >= 60


# ------------------------------------------------------------------------------------ loaders
def _tiny_safetensors(path: Path, tensors) -> None:
    from sculptjax.io.weights import save_safetensors

    save_safetensors(path, tensors)


def _loader_cases(d: Path):
    from sculptjax.diffusion.schedules import load_schedule_config
    from sculptjax.io.config_json import read_config_json
    from sculptjax.io.images import load_image
    from sculptjax.io.weights import load_safetensors
    from sculptjax.models.clip_text import read_clip_text_config
    from sculptjax.models.load_unet import load_controlnet, load_unet
    from sculptjax.models.unet_config import UNetConfig
    from sculptjax.models.vae import read_vae_config
    from sculptjax.models.vision_loading import load_hf_folder

    def folder(name, config_text):
        f = d / name
        f.mkdir(exist_ok=True)
        (f / "config.json").write_text(config_text)
        return f

    _tiny_safetensors(d / "ok.safetensors", {"w": np.arange(64, dtype=np.float32)})
    raw = (d / "ok.safetensors").read_bytes()
    (d / "truncated.safetensors").write_bytes(raw[:-40])
    _tiny_safetensors(d / "nan.safetensors", {"layer.weight": np.array([1.0, np.nan], np.float32)})
    (d / "badheader.safetensors").write_bytes(struct.pack("<Q", 4) + b"{bad")
    return [
        ("safetensors-truncated", lambda: load_safetensors(d / "truncated.safetensors"), WeightsError, "'w'"),
        ("safetensors-nan", lambda: load_safetensors(d / "nan.safetensors"), WeightsError, "'layer.weight'"),
        ("safetensors-header", lambda: load_safetensors(d / "badheader.safetensors"), WeightsError,
         "badheader.safetensors"),
        ("safetensors-missing", lambda: load_safetensors(d / "none.safetensors"), MissingWeightsError,
         "none.safetensors"),
        ("config-list", lambda: UNetConfig.from_file(folder("unet_list", "[1, 2]") / "config.json"), ConfigError,
         "JSON object"),
        ("config-wrong-type", lambda: UNetConfig.from_file(
            folder("unet_two", json.dumps({"layers_per_block": "two"})) / "config.json"),
         ConfigError, "layers_per_block"),
        ("controlnet-invalid-json", lambda: load_controlnet(folder("cn_bad", "{oops")), ConfigError,
         "cn_bad/config.json"),
        ("unet-invalid-json", lambda: load_unet(folder("unet_bad", "{oops")), ConfigError, "unet_bad/config.json"),
        ("vae-wrong-type", lambda: read_vae_config(folder("vae_boc", json.dumps({"block_out_channels": "abc"}))),
         ConfigError, "block_out_channels"),
        ("vae-missing", lambda: read_vae_config(d / "nowhere"), MissingWeightsError, "nowhere"),
        ("clip-text-list", lambda: read_clip_text_config(folder("clip_list", "[]")), ConfigError, "clip_list"),
        ("scheduler-invalid-json", lambda: load_schedule_config(folder("sched", "{x") / "config.json"),
         ConfigError, "sched/config.json"),
        ("vision-config-list", lambda: load_hf_folder(folder("vit_list", "[]"), "facebook/dino-vits16", ("vit",),
                                                      "ViTModel"), ConfigError, "vit_list"),
        ("config-json-missing", lambda: read_config_json(d / "none" / "config.json"), MissingWeightsError, "none"),
        ("image-bomb", lambda: load_image(d / "bomb.png"), InputError, "bomb.png"),
    ]


_LOADER_IDS = ["safetensors-truncated", "safetensors-nan", "safetensors-header", "safetensors-missing",
               "config-list", "config-wrong-type", "controlnet-invalid-json", "unet-invalid-json",
               "vae-wrong-type", "vae-missing", "clip-text-list", "scheduler-invalid-json",
               "vision-config-list", "config-json-missing", "image-bomb"]


@pytest.mark.parametrize("which", _LOADER_IDS)
def test_loader_errors_are_typed_and_name_the_file(which, files):
    cases = {c[0]: c[1:] for c in _loader_cases(files)}
    fn, kind, expected = cases[which]
    with pytest.raises(SculptError) as info:
        fn()
    assert isinstance(info.value, kind), repr(info.value)
    assert expected in " ".join(str(info.value).split())


def test_nonfinite_weights_load_with_the_opt_out(files, monkeypatch):
    from sculptjax.io.weights import ALLOW_NONFINITE_ENV, load_safetensors

    _tiny_safetensors(files / "nan2.safetensors", {"b": np.array([np.inf, 2.0], np.float32)})
    assert np.isinf(load_safetensors(files / "nan2.safetensors", allow_nonfinite=True)["b"][0])
    monkeypatch.setenv(ALLOW_NONFINITE_ENV, "1")
    assert np.isinf(load_safetensors(files / "nan2.safetensors")["b"][0])


def test_obj_with_missing_material_library_warns(files):
    from sculptjax.io.meshes import load_mesh

    (files / "nomtl.obj").write_text("mtllib gone.mtl\n" + _TETRA)
    with pytest.warns(UserWarning, match="gone.mtl"):
        mesh = load_mesh(files / "nomtl.obj")
    assert mesh.num_faces == 4


def test_hf_cache_dir_follows_the_environment(monkeypatch, tmp_path):
    from sculptjax.io.weights import hf_cache_dir

    monkeypatch.delenv("HF_HUB_CACHE", raising=False)
    monkeypatch.setenv("HF_HOME", str(tmp_path / "home"))
    assert hf_cache_dir() == tmp_path / "home" / "hub"
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub2"))
    assert hf_cache_dir() == tmp_path / "hub2"


# ------------------------------------------------------------------- rig and segment
_BIG_TETRA = _TETRA.replace("0.5", "1e39")

# (id, argv as in CLI_CASES plus {sam_*} folders, what stderr must name); segment's messages speak
# of its own flags, never of config keys (mask.weights) or flags it does not have (--mask)
RIG_SEGMENT_CASES = [
    ("rig-folder-as-mesh", "rig {d} --out {out}.json", "is a folder"),
    ("render-folder-as-mesh", "render {d} --out {out}", "is a folder"),
    ("reconstruct-folder-as-image", "reconstruct {d} --out {out}", "is a folder"),
    ("rig-overflowing-coordinates", "rig {d}/big.obj --out {out}.json", "float32"),
    ("rig-voxel-resolution-above-max", "rig {d}/mesh.obj --out {out}.json --voxel-resolution 512",
     "--voxel-resolution"),
    ("rig-voxel-resolution-text", "rig {d}/mesh.obj --out {out}.json --voxel-resolution many", "--voxel-resolution"),
    ("segment-folder-as-image", "segment {d} --out {out}", "is a folder"),
    ("segment-point-without-sam", "segment {d}/img.png --point 5,5 --out {out}", "--weights"),
    ("segment-box-without-sam", "segment {d}/img.png --box 1,1,20,20 --out {out}", "--weights"),
    ("segment-point-outside", "segment {d}/img.png --point 5000,10 --out {out}", "--point [5000, 10] lies outside"),
    ("segment-point-negative", "segment {d}/img.png --point -5,10 --out {out}", "--point [-5, 10] lies outside"),
    ("segment-point-nan", "segment {d}/img.png --point nan,3 --out {out}", "--point"),
    ("segment-point-inf", "segment {d}/img.png --point 3,inf --out {out}", "finite"),
    ("segment-box-inverted", "segment {d}/img.png --box 20,20,5,5 --out {out}", "x1 < x0"),
    ("segment-box-outside", "segment {d}/img.png --box 0,0,500,10 --out {out}", "--box [0, 0, 500, 10] lies outside"),
    ("segment-box-outside-with-sam", "segment {d}/img.png --box 0,0,500,10 --weights {sam_ok} --out {out}",
     "lies outside"),
    ("segment-no-object", "segment {d}/flat.png --out {out}", "uniform"),
    ("segment-weights-empty-folder", "segment {d}/img.png --point 5,5 --weights {sam_empty} --out {out}",
     "config.json"),
    ("segment-weights-missing", "segment {d}/img.png --weights {d}/nowhere --out {out}", "nowhere"),
    ("segment-weights-corrupt-config", "segment {d}/img.png --point 5,5 --weights {sam_badjson} --out {out}",
     "config.json"),
    ("segment-weights-truncated", "segment {d}/img.png --point 5,5 --weights {sam_truncated} --out {out}",
     "safetensors"),
    ("segment-too-many-megapixels", "segment {d}/big64mp.png --out {out}", "8000x8000 (64 megapixels)"),
    ("segment-max-megapixels-0", "segment {d}/img.png --max-megapixels 0 --out {out}", "--max-megapixels"),
    ("segment-out-deep-refused", "segment {d}/img.png --point 5,5 --out {out}/x/y", "--weights"),
]


@pytest.fixture(scope="module")
def sam_folders(files):
    """SAM folders that fail to load: empty, a corrupt config.json, a truncated safetensors file."""
    from tests.models.sam_folder import tiny_sam_config

    (files / "big.obj").write_text(_BIG_TETRA)
    (files / "big64mp.png").write_bytes(_png_claiming(8000, 8000))
    Image.fromarray(np.full((32, 32, 3), 128, np.uint8), "RGB").save(files / "flat.png")
    d = files / "sam"
    (d / "empty").mkdir(parents=True)
    (d / "badjson").mkdir()
    (d / "badjson" / "config.json").write_text("{oops")
    tiny_sam_config().save_pretrained(d / "truncated")
    _tiny_safetensors(d / "truncated" / "model.safetensors", {"w": np.arange(64, dtype=np.float32)})
    raw = (d / "truncated" / "model.safetensors").read_bytes()
    (d / "truncated" / "model.safetensors").write_bytes(raw[:-40])
    tiny_sam_config().save_pretrained(d / "ok")  # valid as far as the prompt check goes
    return {f"sam_{k}": d / k for k in ("empty", "badjson", "truncated", "ok")}


@pytest.mark.parametrize("case", RIG_SEGMENT_CASES, ids=[c[0] for c in RIG_SEGMENT_CASES])
def test_rig_and_segment_bad_input_is_one_line_in_the_commands_words(case, files, sam_folders, tmp_path, capsys,
                                                                      monkeypatch):
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path.parent / "no_hf_cache"))  # no SAM folder is found
    _, template, expected = case
    out = tmp_path / "out"
    argv = [a.format(d=files, out=out, **sam_folders) for a in shlex.split(template)]
    rc, _, err = run_cli(argv, capsys)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert expected in lines[0], lines[0]
    assert "np." not in lines[0] and "mask.weights" not in lines[0] and "--mask " not in lines[0], lines[0]
    assert "warning" not in err
    assert not out.exists(), files_under(out)
    assert [p.name for p in tmp_path.iterdir()] == [], "nothing beside --out either"


# ------------------------------------------------------------------- editor: files it reads
_EDITOR_SPECS = {
    "zero_axis.yaml": "edits:\n  - {op: translate, by: [0, 0, 0.1]}\n  - {op: rotate, axis: [0, 0, 0], degrees: 10}\n",
    "no_vertex.yaml": "edits:\n  - {op: drag, handles: {near: [9, 9, 9], radius: 0.01}, by: [0, 0, 0.1]}\n",
    "scale0.yaml": "edits:\n  - {op: rotate, degrees: 10}\n  - {op: scale, factor: 0}\n",
}
# (id, command, what the one line must name, what it must not)
EDITOR_CASES = [
    ("editor-edit-image", "editor {e}/mesh.obj --edit {e}/photo.png --out {out}", "photo.png is not UTF-8", None),
    ("editor-skeleton-image", "editor {e}/mesh.obj --skeleton {e}/photo.png --out {out}", "photo.png is not UTF-8",
     None),
    ("editor-binary-skeleton-beside", "editor {e}/rigged/mesh.obj --out {out}", "skeleton.json is not UTF-8", None),
    ("editor-edit-folder", "editor {e}/mesh.obj --edit {e}/rigged --out {out}", "is a folder", None),
    ("editor-zero-axis", "editor {e}/mesh.obj --edit {e}/zero_axis.yaml --out {out}", "zero_axis.yaml:3",
     "mesh.obj"),
    ("editor-no-vertex", "editor {e}/mesh.obj --edit {e}/no_vertex.yaml --out {out}/deep/x/y", "no_vertex.yaml:2",
     "mesh.obj"),
    ("editor-scale-0", "editor {e}/mesh.obj --edit {e}/scale0.yaml --out {out}", "scale0.yaml:3", "mesh.obj"),
    ("editor-allow-origin", "editor {e}/mesh.obj --allow-origin localhost:8080 --out {out}", "--allow-origin", None),
]


@pytest.fixture(scope="module")
def editor_files(tmp_path_factory):
    e = tmp_path_factory.mktemp("editor_inputs")
    (e / "mesh.obj").write_text(_TETRA)
    (e / "photo.png").write_bytes(_png_claiming(4, 4))
    (e / "rigged").mkdir()
    (e / "rigged" / "mesh.obj").write_text(_TETRA)
    (e / "rigged" / "skeleton.json").write_bytes(b"\xff\xfe{\x00\x89PNG")
    for name, text in _EDITOR_SPECS.items():
        (e / name).write_text(text)
    return e


@pytest.mark.parametrize("case", EDITOR_CASES, ids=[c[0] for c in EDITOR_CASES])
def test_editor_refuses_before_any_folder_exists(case, editor_files, tmp_path, capsys):
    _, template, expected, absent = case
    out = tmp_path / "out"
    argv = [a.format(e=editor_files, out=out) for a in shlex.split(template)]
    default_out = (Path.cwd() / "editor_out").exists()
    rc, _, err = run_cli(argv, capsys)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert expected in lines[0], lines[0]
    assert absent is None or absent not in lines[0], lines[0]
    assert [p.name for p in tmp_path.iterdir()] == [], "no --out folder, nor any folder on its way"
    assert (Path.cwd() / "editor_out").exists() == default_out
