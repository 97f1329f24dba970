"""Which files the panel may name (the path rule).

A path typed in the panel (*load edit YAML*), and every file an edit loaded that way names (an
``add`` mesh, a ``carve`` mold), is read only when it lies, after symbolic links are resolved,
under one of the panel's roots: the mesh's folder, the ``--out`` folder and the working
directory. Files named on the command line (``MESH``, ``--skeleton``, ``--edit``) are the user's
own choice and are not limited. A read error (no permission, a folder, a binary file) comes back
as an ``InputError`` for the status line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, Iterable, Optional, Sequence, Tuple

from sculptjax.editor.inputs import read_text_file
from sculptjax.errors import InputError

__all__ = ["panel_roots", "panel_path", "read_panel_text", "check_edit_files"]


def panel_roots(mesh_path, out_dir, cwd=None) -> Tuple[Path, ...]:
    """The folders the panel may read under: the mesh's, ``out_dir`` and the working directory."""
    base = Path.cwd() if cwd is None else Path(cwd)
    roots = [Path(mesh_path).parent, Path(out_dir), base]
    seen: Dict[Path, None] = {}
    for r in roots:
        seen.setdefault((base / r).resolve(), None)
    return tuple(seen)


def _under(p: Path, roots: Iterable[Path]) -> bool:
    return any(p == r or p.is_relative_to(r) for r in roots)


def panel_path(text: str, roots: Sequence[Path], what: str = "file") -> Path:
    """The file ``text`` names (relative to the working directory), resolved; InputError when it
    lies outside every root."""
    raw = str(text).strip()
    if not raw:
        raise InputError(f"type the path of the {what} first")
    p = Path(raw)
    resolved = (p if p.is_absolute() else Path.cwd() / p).resolve()
    if not _under(resolved, roots):
        raise InputError(f"{what} {raw} lies outside the folders the editor's panel may read "
                         f"({', '.join(str(r) for r in roots)}); copy it into one of them")
    return resolved


def read_panel_text(text: str, roots: Sequence[Path], what: str = "edit spec") -> Tuple[Path, str]:
    """(path, its UTF-8 text) for a path typed in the panel, under the path rule."""
    p = panel_path(text, roots, what)
    return p, read_text_file(p, what)


def check_edit_files(edits: Iterable[Dict[str, Any]], roots: Sequence[Path],
                     builtin: Optional[Dict[str, Sequence[str]]] = None) -> None:
    """InputError when an edit names a file (``add`` mesh, ``carve`` mold; absolute, as
    ``events.load_edit_text`` makes them) outside the roots; built-in names pass."""
    if builtin is None:
        from sculptjax.deform.carve import MOLDS
        from sculptjax.deform.compose import PRIMITIVES

        builtin = {"add": PRIMITIVES, "carve": MOLDS}
    keys = {"add": "mesh", "carve": "mold"}
    for i, e in enumerate(edits):
        key = keys.get(e.get("op"))
        if key is None or e.get(key) in builtin[e["op"]]:
            continue
        panel_path(str(e[key]), roots, f"edit {i} ({e['op']}): {key} file")
