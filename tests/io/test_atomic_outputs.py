"""Outputs land whole or not at all: a full disk, a folder in the way and a killed render leave no
partial set; the next run into the folder removes what a killed writer left; modes follow the umask.

The ``render`` command runs for real except for the rasterizer, which ``_FAST_RENDER`` replaces by
a fixed image (its compilation would cost minutes; what is tested here is how the set is written).
"""

import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sculptjax.cli import main
from sculptjax.errors import InputError
from sculptjax.io.atomic import atomic_output_set, atomic_path, remove_stale_temporaries

_TETRA = "v 0 0 0\nv 0.5 0 0\nv 0 0.5 0\nv 0 0 0.5\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
_SET = {"rgb.png", "mask.png", "depth.exr", "control_depth.png"}
_REPO = Path(__file__).resolve().parents[2]


def _names(folder: Path):
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []


def _temporaries(folder: Path):
    return [p for p in folder.rglob("*") if ".tmp" in p.name]


@pytest.fixture(scope="module")
def mesh_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("atomic") / "tetra.obj"
    p.write_text(_TETRA)
    return p


_FAST_RENDER = """
import importlib
import numpy as np
raster_render = importlib.import_module("sculptjax.raster.render")  # the package re-exports a function of that name

def fixed_render(scene, **kwargs):
    h, w = scene.camera.height, scene.camera.width
    z = np.zeros((h, w), np.float32)
    z[h // 4:, w // 4:] = 3.5
    m = (z > 0).astype(np.float32)
    return raster_render.RenderResult(rgb=np.dstack([m] * 3), mask=m, depth=z, normals=None, control_depth=m)

raster_render.render = fixed_render
"""


@pytest.fixture()
def fast_render():
    import importlib

    raster_render = importlib.import_module("sculptjax.raster.render")
    real = raster_render.render
    exec(_FAST_RENDER, {})
    yield
    raster_render.render = real


def _render(mesh, out, capsys):
    capsys.readouterr()
    try:
        rc = main(["render", str(mesh), "--out", str(out), "--size", "16"])
    except SystemExit as e:
        rc = e.code
    return rc, capsys.readouterr().err


def test_files_follow_the_umask_and_sets_land_together(tmp_path):
    old = os.umask(0o022)
    try:
        with atomic_output_set(tmp_path / "out") as stage:
            (stage / "a.txt").write_text("a")
            with atomic_path(stage / "sub" / "b.txt") as tmp:
                tmp.write_text("b")
            assert not (tmp_path / "out").exists()
    finally:
        os.umask(old)
    assert (tmp_path / "out" / "sub" / "b.txt").read_text() == "b"
    assert (tmp_path / "out" / "a.txt").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "out" / "sub" / "b.txt").stat().st_mode & 0o777 == 0o644
    assert _names(tmp_path) == ["out"]


def test_a_failing_set_leaves_nothing_and_a_folder_in_the_way_is_an_input_error(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("keep")
    with pytest.raises(RuntimeError):
        with atomic_output_set(out) as stage:
            (stage / "new.txt").write_text("x")
            raise RuntimeError("boom")
    assert _names(out) == ["old.txt"] and _names(tmp_path) == ["out"]
    (out / "b.txt").mkdir()
    with pytest.raises(InputError, match="b.txt"):
        with atomic_output_set(out) as stage:
            (stage / "a.txt").write_text("a")
            (stage / "b.txt").write_text("b")
    assert _names(out) == ["b.txt", "old.txt"] and _names(tmp_path) == ["out"]
    with pytest.raises(InputError, match="in the way"):
        with atomic_path(out / "b.txt") as tmp:
            tmp.write_text("b")


def test_oserror_while_writing_names_the_path(tmp_path, monkeypatch):
    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(InputError, match=r"x\.txt: No space left on device"):
        with atomic_path(tmp_path / "x.txt") as tmp:
            full(tmp)
    assert _names(tmp_path) == []


def test_stale_temporaries_of_dead_writers_are_removed_live_ones_kept(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    (tmp_path / f".rgb.{dead}-0123abcd.tmp.png").write_text("partial")
    (tmp_path / ".mask.k3j_x9ab.tmp.png").write_text("partial, older unowned name")
    (tmp_path / f".out.{dead}-0123abcd.tmp").mkdir()
    live = tmp_path / f".rgb.{os.getpid()}-0123abcd.tmp.png"
    live.write_text("being written")
    (tmp_path / "user.tmp.png").write_text("not ours")
    assert remove_stale_temporaries(tmp_path) == 3
    assert _names(tmp_path) == sorted([live.name, "user.tmp.png"])


def _mount_small_tmpfs(where: Path, size: str) -> bool:
    if os.geteuid() != 0:
        return False
    where.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                          capture_output=True)
    return proc.returncode == 0


def test_render_onto_a_full_disk_is_one_line_and_leaves_no_partial_set(mesh_file, tmp_path, capsys, monkeypatch,
                                                                       fast_render):
    disk = tmp_path / "disk"
    mounted = _mount_small_tmpfs(disk, "8k")
    try:
        if not mounted:  # no mount here: the disk fills up at the third file of the set
            disk.mkdir(exist_ok=True)
            from sculptjax.io import depth

            def no_space(*a, **k):
                raise OSError(errno.ENOSPC, "No space left on device")
            monkeypatch.setattr(depth, "save_depth_exr", no_space)
        out = disk / "out"
        rc, err = _render(mesh_file, out, capsys)
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
        assert "No space left on device" in lines[0] and "out" in lines[0]
        assert _names(disk) == []  # no --out, no staging folder
    finally:
        if mounted:
            subprocess.run(["umount", str(disk)], check=True)


_KILLED_RENDER = _FAST_RENDER + """
import sys, time
from pathlib import Path
import sculptjax.io.depth as depth
from sculptjax.cli import main
from sculptjax.io.atomic import atomic_path

out, marker = Path(sys.argv[2]), Path(sys.argv[3])

def hang_mid_write(path, *a, **k):
    with atomic_path(out / "partial.bin") as tmp:  # a temporary inside --out as well
        tmp.write_bytes(b"half")
        with atomic_path(path) as t2:
            t2.write_bytes(b"half an exr")
            marker.write_text("writing")
            time.sleep(600)

depth.save_depth_exr = hang_mid_write
main(["render", sys.argv[1], "--out", str(out), "--size", "16"])
"""


def test_a_killed_render_leaves_no_set_and_the_next_run_cleans_up(mesh_file, tmp_path, capsys, fast_render):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("the user's own file")
    marker = tmp_path / "marker"
    env = dict(os.environ, PYTHONPATH=str(_REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_RENDER, str(mesh_file), str(out), str(marker)],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300
        while not marker.exists():
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the render never reached its depth file"
            time.sleep(0.2)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert not (_SET & set(_names(out))), "a killed run left part of its set"
    assert _temporaries(tmp_path), "the kill should have caught the render mid-write"
    rc, err = _render(mesh_file, out, capsys)
    assert rc == 0, err
    assert set(_names(out)) == _SET | {"notes.txt"}
    assert _temporaries(tmp_path) == []
    assert _names(tmp_path) == ["marker", "out"]


def test_render_with_a_folder_in_the_way_is_one_line_and_moves_nothing(mesh_file, tmp_path, capsys, fast_render):
    out = tmp_path / "out"
    (out / "depth.exr").mkdir(parents=True)
    rc, err = _render(mesh_file, out, capsys)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert str(out / "depth.exr") in lines[0]
    assert _names(out) == ["depth.exr"] and _names(tmp_path) == ["out"]
