"""Atomic file writing: write to a temporary name beside the target, then rename.

``atomic_path`` does it for one file, ``atomic_output_set`` for every file a command writes: they
are written into a staging folder beside the output folder and land together at the end, so a
failed or killed run leaves no partial set. Temporary names carry the writer's process id
(``.NAME.PID-HEX.tmp.EXT``); ``remove_stale_temporaries`` deletes those of processes that no
longer run, and every output set calls it first. Files are created with mode 0666 less the umask,
as other tools' files are. An ``OSError`` while writing (a full disk, a folder in the way, no
permission) becomes an ``InputError`` naming the path and the reason.
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
import shutil
from pathlib import Path
from typing import Dict, Iterator

from sculptjax.errors import InputError, SculptError

__all__ = ["atomic_path", "atomic_output_set", "check_output_dir", "ensure_writable_dir",
           "remove_stale_temporaries", "relocate_paths"]

# .NAME.PID-HEX.tmp[.EXT] (ours) and .NAME.XXXXXXXX.tmp[.EXT] (older mkstemp names, no owner).
_OURS = re.compile(r"^\..+\.(\d+)-[0-9a-f]{8}\.tmp(\..*)?$")
_UNOWNED = re.compile(r"^\..+\.[A-Za-z0-9_]{8}\.tmp(\.[^.]*)?$")


def _reason(e: OSError) -> str:
    return e.strerror or str(e)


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


def _owner_gone(name: str) -> bool:
    m = _OURS.match(name)
    if m is None:
        return _UNOWNED.match(name) is not None
    pid = int(m.group(1))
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

    Only names of the temporary pattern whose writing process is gone are touched, and only those
    starting with ``prefix``. Returns how many were removed.
    """
    folder = Path(folder)
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return 0
    removed = 0
    for e in entries:
        if not e.name.startswith(prefix) or not _owner_gone(e.name):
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


def _temp_name(final: Path, suffix: str) -> Path:
    return final.parent / f".{final.stem}.{os.getpid()}-{secrets.token_hex(4)}.tmp{suffix}"


@contextlib.contextmanager
def atomic_path(path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds.

    The temporary name keeps the final suffix (``suffix`` overrides it) so that libraries which
    choose a format from the extension (PIL, trimesh, OpenEXR) still do so. An OSError raised
    while writing or renaming becomes an InputError naming ``path``.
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
        os.replace(tmp, final)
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


def _commit(stage: Path, out: Path) -> None:
    """Move every file of ``stage`` into ``out``: one rename if ``out`` is new, else file by file
    after checking that nothing is in the way (renames in one file system do not run out of space)."""
    if not out.exists():
        os.rename(stage, out)
        return
    rel = _files_below(stage)
    for r in rel:
        target = out / r
        if target.is_dir():
            raise InputError(f"cannot write {target}: a folder of that name is in the way")
        for parent in r.parents:
            if parent != Path(".") and (out / parent).exists() and not (out / parent).is_dir():
                raise InputError(f"cannot write {target}: {out / parent} is a file, not a folder")
    for r in rel:
        (out / r).parent.mkdir(parents=True, exist_ok=True)
        os.replace(stage / r, out / r)


@contextlib.contextmanager
def atomic_output_set(out) -> Iterator[Path]:
    """Yield a staging folder beside ``out``; move all its files into ``out`` if the block succeeds.

    ``out`` (created only then) receives the whole set or nothing: on an error, or if the process
    is killed, the set stays in the staging folder, which the next output set beside ``out``
    removes. Stale temporaries inside ``out`` are removed too.
    """
    out = Path(out)
    check_output_dir(out)
    parent = out.absolute().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(parent, prefix=f".{out.name}.")
        if out.is_dir():
            remove_stale_temporaries(out)
        stage = parent / f".{out.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp"
        stage.mkdir()
    except OSError as e:
        raise InputError(f"cannot write into {out}: {_reason(e)}") from None
    try:
        yield stage
        _commit(stage, out)
    except InputError as e:  # name the file as the user will find it, not its staging name
        raise InputError(str(e).replace(str(stage), str(out))) from None
    except SculptError:
        raise
    except OSError as e:
        raise InputError(f"cannot write the outputs into {out}: {_reason(e)} "
                         "(check free space and permissions; nothing was written)") from None
    finally:
        shutil.rmtree(stage, ignore_errors=True)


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
