"""Atomic file writing: write to a temporary name beside the target, then rename.

``atomic_path`` does it for one file, ``atomic_output_set`` for every file a command writes: they
are written into a staging folder beside the output folder and land together at the end, so a
failed or killed run leaves no partial set, and a failed commit leaves exactly the old set.

The order of a commit, and what each step leaves if it fails:

1. Each written file is fsynced (``atomic_path`` before its own rename, the set at its commit).
2. ``out`` does not exist: the staging folder is renamed to ``out`` (one rename, whole or nothing).
3. ``out`` exists: the set is checked for anything in the way first; then file by file, an old file
   of the same name is moved into a backup folder inside ``out`` and the new one moved in. Every
   move is journalled; if one fails, the journal is undone in reverse order (the old files move
   back, the new ones back into the staging folder, created sub-folders are removed), so ``out``
   holds exactly its old set.
4. The folders that received files are fsynced; then the staging folder and the backup are removed.

The staging folder lies beside ``out`` (beside the folder it links to, if ``out`` is a link), so
the renames stay on one file system unless ``out`` is a mount point (then the first move fails and
is undone). When the set cannot land (something in the way, a rename refused), the staging folder
is kept under the name ``OUT.staged-TOKEN`` beside ``out`` and the ``InputError`` names it; if
undoing the journal fails too, the error also names the backup folder that holds the old files. A
commit killed between two moves is finished by the next output set into ``out`` (its staging
folder holds the complete, fsynced set, and the backup folder marks the commit as begun).

Temporary names carry the writer's host name and process id (``.NAME.HOST.PID-HEX.tmp.EXT``);
``remove_stale_temporaries`` deletes only those written on this host by a process that no longer
runs, so writers on other hosts of a shared file system keep theirs; every output set calls it
first. Files are created with mode 0666 less the umask, as other tools' files are. An ``OSError``
while writing (a full disk, a folder in the way, no permission) becomes an ``InputError`` naming
the path and the reason.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import secrets
import shutil
import socket
from pathlib import Path
from typing import Dict, Iterator, List, Tuple

from sculptjax.errors import InputError, SculptError

__all__ = ["atomic_path", "atomic_output_set", "check_output_dir", "ensure_writable_dir",
           "remove_stale_temporaries", "relocate_paths"]

# .NAME.HOST.PID-HEX.tmp[.EXT]; a host name holds no dot once sanitised, so NAME may.
_OURS = re.compile(r"^\.(?P<name>.+)\.(?P<host>[A-Za-z0-9-]+)\.(?P<pid>\d+)-(?P<token>[0-9a-f]{8})\.tmp(\..*)?$")
_BACKUP_TAG = "-old"  # the backup folder inside ``out``: .OUTNAME-old.HOST.PID-HEX.tmp


def _reason(e: OSError) -> str:
    return e.strerror or str(e)


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname())[:48] or "host"


def _temp_tag(token: str | None = None) -> str:
    return f"{_host()}.{os.getpid()}-{token or secrets.token_hex(4)}.tmp"


def check_output_dir(path) -> Path:
    """Check that ``path`` can become an output folder without creating it.

    It must be a writable folder, or not exist below a writable folder. Raises InputError.
    """
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise InputError(f"output folder {p} exists and is not a folder")
        if not os.access(p, os.W_OK | os.X_OK):
            raise InputError(f"output folder {p} is not writable")
        return p
    anc = p.absolute().parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir() or not os.access(anc, os.W_OK | os.X_OK):
        raise InputError(f"cannot create output folder {p}: {anc} is not a writable folder")
    return p


def ensure_writable_dir(path) -> Path:
    """Create ``path`` (and parents) if needed and check it is a writable folder."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"cannot create output folder {p}: {_reason(e)}") from None
    if not p.is_dir() or not os.access(p, os.W_OK):
        raise InputError(f"output folder {p} is not a writable directory")
    remove_stale_temporaries(p)
    return p


def _stale(name: str) -> bool:
    """Whether ``name`` is a temporary written on this host by a process that no longer runs."""
    m = _OURS.match(name)
    if m is None or m.group("host") != _host():
        return False
    pid = int(m.group("pid"))
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except OSError:  # the process exists but belongs to someone else
        return False
    return False


def remove_stale_temporaries(folder, prefix: str = ".") -> int:
    """Delete temporaries (files or staging folders) in ``folder`` left by killed writers.

    Only names of the temporary pattern written on this host by a process that is gone are
    touched, and only those starting with ``prefix``. Returns how many were removed.
    """
    folder = Path(folder)
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return 0
    removed = 0
    for e in entries:
        if not e.name.startswith(prefix) or not _stale(e.name):
            continue
        try:
            if e.is_dir(follow_symlinks=False):
                shutil.rmtree(e.path)
            else:
                os.unlink(e.path)
            removed += 1
        except OSError:
            pass
    return removed


def _fsync(path: Path, directory: bool = False) -> None:
    """Flush ``path``'s data (a file) or its entries (a folder) to the disk."""
    flags = os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0)
    try:
        fd = os.open(path, flags)
    except OSError:
        if directory:  # some platforms cannot open a folder; its entries are then flushed by the system
            return
        raise
    try:
        os.fsync(fd)
    except OSError as e:
        if e.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):  # a file system without fsync
            raise
    finally:
        os.close(fd)


def _temp_name(final: Path, suffix: str) -> Path:
    return final.parent / f".{final.stem}.{_temp_tag()}{suffix}"


@contextlib.contextmanager
def atomic_path(path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds.

    The temporary name keeps the final suffix (``suffix`` overrides it) so that libraries which
    choose a format from the extension (PIL, trimesh, OpenEXR) still do so. The file is fsynced
    before the rename and its folder after. An OSError raised while writing or renaming becomes an
    InputError naming ``path``.
    """
    final = Path(path)
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = _temp_name(final, final.suffix if suffix is None else suffix)
        os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
    except OSError as e:
        raise InputError(f"cannot write {final}: {_reason(e)}") from None
    try:
        yield tmp
        if final.is_dir():
            raise InputError(f"cannot write {final}: a folder of that name is in the way")
        _fsync(tmp)
        os.replace(tmp, final)
        _fsync(final.parent, directory=True)
    except SculptError:
        raise
    except OSError as e:
        raise InputError(f"cannot write {final}: {_reason(e)} (check free space and permissions)") from None
    finally:
        with contextlib.suppress(OSError):
            if tmp.exists():
                tmp.unlink()


def _files_below(folder: Path) -> list:
    return sorted(p.relative_to(folder) for p in folder.rglob("*") if not p.is_dir())


def _check_nothing_in_the_way(rel: List[Path], out: Path) -> None:
    for r in rel:
        target = out / r
        if target.is_dir():
            raise InputError(f"cannot write {target}: a folder of that name is in the way")
        for parent in r.parents:
            if parent != Path(".") and (out / parent).exists() and not (out / parent).is_dir():
                raise InputError(f"cannot write {target}: {out / parent} is a file, not a folder")


class _CommitFailed(Exception):
    """A commit that could not land: the error, and where undoing it failed, the backup folder."""

    def __init__(self, error: BaseException, backup: Path | None = None, undo_error: OSError | None = None):
        super().__init__(_reason(error) if isinstance(error, OSError) else repr(error))
        self.error, self.backup, self.undo_error = error, backup, undo_error


class _Journal:
    """The moves and folder creations of a commit into an existing folder, to undo in reverse."""

    def __init__(self, stage: Path, out: Path, backup: Path):
        self.stage, self.out, self.backup = stage, out, backup
        self.steps: List[Tuple[str, Path]] = []

    def make_dirs(self, folder: Path) -> None:
        missing = [p for p in [folder, *folder.parents] if not p.exists()]
        for p in reversed(missing):
            os.mkdir(p)
            self.steps.append(("mkdir", p))

    def move_aside(self, r: Path) -> None:
        self.make_dirs((self.backup / r).parent)
        os.replace(self.out / r, self.backup / r)
        self.steps.append(("aside", r))

    def move_in(self, r: Path) -> None:
        self.make_dirs((self.out / r).parent)
        os.replace(self.stage / r, self.out / r)
        self.steps.append(("in", r))

    def undo(self) -> None:
        """Undo every step, latest first; raises OSError where a step cannot be undone."""
        while self.steps:
            kind, p = self.steps[-1]
            if kind == "in":
                os.replace(self.out / p, self.stage / p)
            elif kind == "aside":
                os.replace(self.backup / p, self.out / p)
            else:
                os.rmdir(p)
            self.steps.pop()


def _merge_into(stage: Path, out: Path, token: str) -> None:
    """Move every file of ``stage`` into the existing ``out`` so that it holds the old set or the new."""
    try:
        rel = _files_below(stage)
    except OSError as e:
        raise _CommitFailed(e) from None
    _check_nothing_in_the_way(rel, out)
    backup = out / f".{out.name}{_BACKUP_TAG}.{_temp_tag(token)}"
    journal = _Journal(stage, out, backup)
    try:
        journal.make_dirs(backup)
        for r in rel:
            if (out / r).exists() or (out / r).is_symlink():
                journal.move_aside(r)
            journal.move_in(r)
        for folder in sorted({out, *((out / r).parent for r in rel)}, key=lambda p: len(p.parts), reverse=True):
            _fsync(folder, directory=True)
    except BaseException as e:  # an OSError, or an interrupt between two moves
        try:
            journal.undo()
        except OSError as e2:
            raise _CommitFailed(e, backup=backup, undo_error=e2) from None
        if isinstance(e, OSError):
            raise _CommitFailed(e) from None
        raise
    shutil.rmtree(stage, ignore_errors=True)  # the stage first: a backup without a stage is a finished commit
    shutil.rmtree(backup, ignore_errors=True)


def _commit(stage: Path, out: Path, token: str) -> None:
    """Land the files of ``stage`` in ``out``: one folder rename if ``out`` is new, else a merge."""
    try:
        for folder in [stage, *(p for p in stage.rglob("*") if p.is_dir())]:
            for f in folder.iterdir():
                if not f.is_dir():
                    _fsync(f)
            _fsync(folder, directory=True)
    except OSError as e:
        raise _CommitFailed(e) from None
    if not out.exists():
        try:
            os.rename(stage, out)
        except OSError as e:
            if e.errno not in (errno.EEXIST, errno.ENOTEMPTY) or not out.is_dir():
                raise _CommitFailed(e) from None
        else:
            with contextlib.suppress(OSError):  # the set has landed whole; only its entry's flush is unsure
                _fsync(out.absolute().parent, directory=True)
            return
    _merge_into(stage, out, token)  # out existed, or another writer created it meanwhile


def _finish_interrupted_commits(out: Path) -> None:
    """Finish the commits into ``out`` of writers killed between two moves (see the module notes)."""
    if not out.is_dir():
        return
    tag = f".{out.name}{_BACKUP_TAG}."
    for backup in list(out.iterdir()):
        if not backup.name.startswith(tag) or not _stale(backup.name):
            continue
        stage = out.absolute().parent / f".{out.name}.{backup.name[len(tag):]}"
        if stage.is_dir():
            for r in _files_below(stage):
                (out / r).parent.mkdir(parents=True, exist_ok=True)
                os.replace(stage / r, out / r)
            _fsync(out, directory=True)
            shutil.rmtree(stage, ignore_errors=True)
        shutil.rmtree(backup, ignore_errors=True)


def _keep_staged_set(stage: Path, out: Path, token: str) -> Path:
    """Rename the staging folder to a name no sweep removes; the staging name if that fails too."""
    kept = stage.parent / f"{out.name}.staged-{token}"
    try:
        os.rename(stage, kept)
        return kept
    except OSError:
        return stage


def _failure_message(e: _CommitFailed, out: Path, kept: Path) -> str:
    where = f"the new outputs are kept in {kept}; move them into {out} once the cause is fixed"
    if e.backup is None:
        state = "holds its old files unchanged" if out.exists() else "was not created"
        return f"cannot move the outputs into {out}: {e} (check free space and permissions); {out} {state} " \
               f"and {where}"
    return f"cannot move the outputs into {out}: {e}, and undoing the move failed ({_reason(e.undo_error)}): " \
           f"{out} holds part of the new set, the old files it replaced are in {e.backup}, and the rest of " \
           f"the new set is in {kept}"


@contextlib.contextmanager
def atomic_output_set(out) -> Iterator[Path]:
    """Yield a staging folder beside ``out``; move all its files into ``out`` if the block succeeds.

    ``out`` (created only then) receives the whole set or keeps exactly its old files: on an error
    in the block, or if the process is killed while writing, the set stays in the staging folder,
    which the next output set beside ``out`` removes; when the finished set cannot land, the
    staging folder is kept and the error names it. Stale temporaries inside ``out`` are removed too.
    """
    out = Path(out)
    check_output_dir(out)
    if out.is_symlink() and out.is_dir():  # stage beside the real folder: renames cannot cross file systems
        out = out.resolve()
    parent = out.absolute().parent
    token = secrets.token_hex(4)
    created = [p for p in [parent, *parent.parents] if not p.exists()]  # removed again if the set fails
    try:
        parent.mkdir(parents=True, exist_ok=True)
        _finish_interrupted_commits(out)
        remove_stale_temporaries(parent, prefix=f".{out.name}.")
        if out.is_dir():
            remove_stale_temporaries(out)
        stage = parent / f".{out.name}.{_temp_tag(token)}"
        stage.mkdir()
    except OSError as e:
        raise InputError(f"cannot write into {out}: {_reason(e)}") from None
    try:
        yield stage
    except BaseException as e:  # the set is incomplete: drop it, and the folders made for it
        shutil.rmtree(stage, ignore_errors=True)
        for folder in created:
            with contextlib.suppress(OSError):
                folder.rmdir()
        if isinstance(e, InputError):  # name the file as the user will find it, not its staging name
            raise InputError(str(e).replace(str(stage), str(out))) from None
        if isinstance(e, OSError):
            raise InputError(f"cannot write the outputs into {out}: {_reason(e)} "
                             "(check free space and permissions; nothing was written)") from None
        raise
    try:
        _commit(stage, out, token)
    except InputError as e:  # something in the way, found before any move
        kept = _keep_staged_set(stage, out, token)
        raise InputError(f"{e}; nothing was moved into {out}, the new outputs are kept in {kept}") from None
    except _CommitFailed as e:
        raise InputError(_failure_message(e, out, _keep_staged_set(stage, out, token))) from None


def relocate_paths(paths: Dict[str, str], stage, out) -> Dict[str, str]:
    """Paths written under the staging folder ``stage``, as they lie under ``out`` after the commit."""
    stage, out = Path(stage), Path(out)
    moved = {}
    for k, v in paths.items():
        p = Path(v)
        try:
            moved[k] = str(out / p.relative_to(stage))
        except ValueError:
            moved[k] = str(v)
    return moved
