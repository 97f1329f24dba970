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
from sculptjax.io import atomic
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
    with pytest.raises(InputError, match="b.txt") as info:
        with atomic_output_set(out) as stage:
            (stage / "a.txt").write_text("a")
            (stage / "b.txt").write_text("b")
    assert _names(out) == ["b.txt", "old.txt"]
    kept = [p for p in tmp_path.iterdir() if p.name != "out"]
    assert len(kept) == 1 and str(kept[0]) in str(info.value) and _names(kept[0]) == ["a.txt", "b.txt"]
    with pytest.raises(InputError, match="in the way"):
        with atomic_path(out / "b.txt") as tmp:
            tmp.write_text("b")


def test_a_failing_set_into_a_deep_new_folder_leaves_no_folder(tmp_path):
    with pytest.raises(InputError, match="disk full"):
        with atomic_output_set(tmp_path / "a" / "b" / "out") as stage:
            (stage / "x.txt").write_text("x")
            raise InputError("disk full")
    assert _names(tmp_path) == []


def test_a_set_into_a_linked_folder_is_staged_beside_the_real_one(tmp_path):
    real = _with_old_set(tmp_path / "disk")
    (tmp_path / "work").mkdir()
    link = tmp_path / "work" / "out"
    link.symlink_to(real, target_is_directory=True)
    seen = []
    with atomic_output_set(link) as stage:
        seen.append(stage.parent)
        (stage / "a.txt").write_text("new a")
    assert seen == [real.parent] and link.is_symlink()
    assert _contents(real) == {**_OLD, "a.txt": "new a"} and _names(tmp_path / "work") == ["out"]


def test_oserror_while_writing_names_the_path(tmp_path, monkeypatch):
    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(InputError, match=r"x\.txt: No space left on device"):
        with atomic_path(tmp_path / "x.txt") as tmp:
            full(tmp)
    assert _names(tmp_path) == []


def _dead_pid() -> str:
    return subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()


def test_stale_temporaries_of_dead_writers_on_this_host_are_removed_others_kept(tmp_path):
    dead, host = _dead_pid(), atomic._host()
    (tmp_path / f".rgb.{host}.{dead}-0123abcd.tmp.png").write_text("partial")
    (tmp_path / f".out.{host}.{dead}-0123abcd.tmp").mkdir()
    kept = [f".rgb.{host}.{os.getpid()}-0123abcd.tmp.png",  # this process: being written
            f".rgb.{host}x.{dead}-0123abcd.tmp.png",  # another host's writer, whose pid says nothing here
            f".rgb.{dead}-0123abcd.tmp.png",  # no host: not provably stale
            "user.tmp.png"]  # not ours
    for name in kept:
        (tmp_path / name).write_text("keep")
    assert remove_stale_temporaries(tmp_path) == 2
    assert _names(tmp_path) == sorted(kept)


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
    assert _names(out) == ["depth.exr"]
    kept = [p for p in tmp_path.iterdir() if p.name != "out"]
    assert len(kept) == 1 and str(kept[0]) in lines[0], "the finished set is kept and named"
    assert set(_names(kept[0])) == _SET


# --------------------------------------------------------------- a rename failing part-way
_OLD = {"a.txt": "old a", "sub/b.txt": "old b", "keep.txt": "the user's own file"}
_NEW = {"a.txt": "new a", "sub/b.txt": "new b", "sub/deeper/c.txt": "new c", "d.txt": "new d"}


def _contents(folder: Path):
    return {str(p.relative_to(folder)): p.read_text() for p in folder.rglob("*") if p.is_file()}


def _folders(folder: Path):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_dir())


def _with_old_set(root: Path) -> Path:
    out = root / "out"
    for rel, text in _OLD.items():
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        (out / rel).write_text(text)
    return out


def _commit_new_set(out: Path):
    with atomic_output_set(out) as stage:
        for rel, text in _NEW.items():
            with atomic_path(stage / rel) as tmp:
                tmp.write_text(text)


class _Renames:
    """os.replace / os.rename, counted; calls numbered in ``fail`` raise ENOSPC instead of moving."""

    def __init__(self, monkeypatch, fail=()):
        self.calls, self.fail, self.real = 0, set(fail), (os.replace, os.rename)
        monkeypatch.setattr(os, "replace", lambda a, b: self._call(0, a, b))
        monkeypatch.setattr(os, "rename", lambda a, b: self._call(1, a, b))

    def _call(self, which, a, b):
        self.calls += 1
        if self.calls in self.fail:
            raise OSError(errno.ENOSPC, "No space left on device")
        return self.real[which](a, b)


def _count_renames(tmp_path, monkeypatch) -> int:
    out = _with_old_set(tmp_path / "count")
    with monkeypatch.context() as m:
        counter = _Renames(m)
        _commit_new_set(out)
    assert _contents(out) == {**_OLD, **_NEW}
    return counter.calls


def test_a_rename_failing_at_any_step_leaves_exactly_the_old_set_or_the_new(tmp_path, monkeypatch):
    total = _count_renames(tmp_path, monkeypatch)
    assert total >= 2 * len(_NEW)  # each file's own rename in the stage, then its move into out
    outcomes = set()
    for n in range(1, total + 1):
        root = tmp_path / f"n{n}"
        out = _with_old_set(root)
        folders = _folders(out)
        with monkeypatch.context() as m:
            _Renames(m, fail={n})
            try:
                _commit_new_set(out)
                failed = None
            except InputError as e:
                failed = str(e)
        got = _contents(out)
        assert got in (_OLD, {**_OLD, **_NEW}), (n, got)
        if got == _OLD:
            assert failed is not None and _folders(out) == folders, (n, failed)
            outcomes.add("old")
        else:
            outcomes.add("new")
        kept = [p for p in root.iterdir() if p.name != "out"]
        if failed is not None and "kept in" in failed:  # the finished set that could not land
            assert len(kept) == 1 and str(kept[0]) in failed and _contents(kept[0]) == _NEW, (n, failed)
        else:
            assert kept == [], (n, failed)
        assert _temporaries(out) == [], (n, failed)
    assert outcomes == {"old"}, "a failure at any rename must leave the old set (the new one lands only whole)"


def test_a_commit_that_cannot_be_undone_names_where_both_sets_are(tmp_path, monkeypatch):
    total = _count_renames(tmp_path, monkeypatch)
    n = total - 1  # the last move but one fails, and every rename after it (the undo) too
    out = _with_old_set(tmp_path / "x")
    with monkeypatch.context() as m:
        _Renames(m, fail=set(range(n, total + 50)))
        with pytest.raises(InputError) as info:
            _commit_new_set(out)
    msg = str(info.value)
    backup = [p for p in out.iterdir() if p.name.startswith(".out-old.")]
    assert len(backup) == 1 and str(backup[0]) in msg and "part of the new set" in msg
    stage = [p for p in out.parent.iterdir() if p.name != "out"]
    assert len(stage) == 1 and str(stage[0]) in msg
    landed = {k: v for k, v in _contents(out).items() if not k.startswith(".out-old.")}
    staged = _contents(stage[0])
    assert {**landed, **staged} == {**_OLD, **_NEW}, "nothing of the new set is lost"
    old_aside = {k.split("/", 1)[1]: v for k, v in _contents(out).items() if k.startswith(".out-old.")}
    assert {**old_aside, **{k: v for k, v in landed.items() if k not in _NEW}}.items() >= {
        k: v for k, v in _OLD.items()}.items(), "nor of the old one"


def test_a_new_folder_that_cannot_be_created_keeps_the_set_and_names_it(tmp_path, monkeypatch):
    out = tmp_path / "out"
    with monkeypatch.context() as m:
        _Renames(m, fail={len(_NEW) + 1})  # after each file's own rename: the folder's
        with pytest.raises(InputError, match="was not created") as info:
            _commit_new_set(out)
    assert not out.exists()
    kept = [p for p in tmp_path.iterdir()]
    assert len(kept) == 1 and str(kept[0]) in str(info.value) and _contents(kept[0]) == _NEW


def test_each_file_is_fsynced_before_its_rename_and_the_folder_after(tmp_path, monkeypatch):
    out = _with_old_set(tmp_path)
    events = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}"))),
                                                 real_fsync(fd))[1])
    monkeypatch.setattr(os, "replace", lambda a, b: (events.append(("replace", str(a), str(b))),
                                                     real_replace(a, b))[1])
    _commit_new_set(out)
    moves_in = [i for i, e in enumerate(events) if e[0] == "replace" and Path(e[2]).parent.name != "" and
                str(out) in e[2] and ".tmp" not in Path(e[2]).name and ".out-old." not in e[2]]
    assert len(moves_in) == len(_NEW)
    for i in moves_in:
        src = events[i][1]
        assert ("fsync", src) in events[:i], f"{src} renamed before it was fsynced"
    last = max(moves_in)
    for folder in {out, out / "sub", out / "sub" / "deeper"}:
        assert ("fsync", str(folder)) in events[last:], f"{folder} not fsynced after the moves"


def test_a_commit_killed_between_two_moves_is_finished_by_the_next_writer(tmp_path):
    out = _with_old_set(tmp_path)
    tag = f"{atomic._host()}.{_dead_pid()}-0123abcd.tmp"
    stage, backup = tmp_path / f".out.{tag}", out / f".out-old.{tag}"
    # the state after the kill: a.txt moved aside and replaced, the rest of the set still staged
    backup.mkdir()
    os.replace(out / "a.txt", backup / "a.txt")
    (out / "a.txt").write_text(_NEW["a.txt"])
    for rel, text in _NEW.items():
        if rel != "a.txt":
            (stage / rel).parent.mkdir(parents=True, exist_ok=True)
            (stage / rel).write_text(text)
    with atomic_output_set(out) as st:
        (st / "e.txt").write_text("e")
    assert _contents(out) == {**_OLD, **_NEW, "e.txt": "e"}
    assert _names(tmp_path) == ["out"]


_KILLED_COMMIT = """
import json, os, sys, time
from pathlib import Path
from sculptjax.io.atomic import atomic_output_set, atomic_path

out, marker, files = Path(sys.argv[1]), Path(sys.argv[2]), json.loads(sys.argv[3])
real_replace, moved_in = os.replace, []

def replace_then_hang(a, b):  # the kill comes after the first file of the set has moved in
    b = Path(b)
    if b.parent == out and not b.name.startswith("."):
        moved_in.append(b)
        if len(moved_in) == 2:
            marker.write_text("mid-commit")
            time.sleep(600)
    return real_replace(a, b)

os.replace = replace_then_hang
with atomic_output_set(out) as stage:
    for rel, text in files.items():
        with atomic_path(stage / rel) as tmp:
            tmp.write_text(text)
"""


def test_a_real_commit_killed_mid_way_is_finished_by_the_next_writer(tmp_path):
    import json

    out = _with_old_set(tmp_path)
    marker = tmp_path.parent / f"{tmp_path.name}.marker"
    env = dict(os.environ, PYTHONPATH=str(_REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_COMMIT, str(out), str(marker), json.dumps(_NEW)],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300
        while not marker.exists():
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the writer never reached its commit"
            time.sleep(0.1)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    visible = {k: v for k, v in _contents(out).items() if not k.startswith(".")}
    assert visible not in (_OLD, {**_OLD, **_NEW}), "the kill should have caught the commit between two moves"
    with atomic_output_set(out) as stage:
        (stage / "e.txt").write_text("e")
    assert _contents(out) == {**_OLD, **_NEW, "e.txt": "e"}
    assert _names(tmp_path) == ["out"]
