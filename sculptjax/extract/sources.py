"""Where a Field comes from: a mesh file (the voxel route) or a field checkpoint (NeRF hook).

``field_loaders()`` lists the loaders in priority order as ``FieldLoader(name, can_load, load)``
with ``can_load(path) -> bool`` and ``load(path, options: ExtractOptions) -> Field``. The mesh
loader is built in. A package adds one without touching this file by exposing a module
attribute ``FIELD_LOADER`` (a FieldLoader or a tuple of the same three things): the NeRF
package (``sculptjax.nerf.FIELD_LOADER``) is looked up by name, and extra modules can be named
in ``extra_modules``. No global registry is mutated.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Callable, NamedTuple, Sequence, Tuple

from sculptjax.errors import InputError
from sculptjax.extract.field import Field

__all__ = ["FieldLoader", "field_loaders", "load_field", "MESH_SUFFIXES"]

MESH_SUFFIXES = (".obj", ".glb", ".gltf", ".ply", ".stl", ".off")
_HOOK_MODULES = ("sculptjax.nerf",)


class FieldLoader(NamedTuple):
    """name: shown in messages; can_load(path) -> bool; load(path, options) -> Field."""

    name: str
    can_load: Callable[[Path], bool]
    load: Callable[[Path, object], Field]


def _is_mesh(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in MESH_SUFFIXES


def _load_mesh_field(path: Path, options) -> Field:
    from sculptjax.extract.voxelize import voxelize
    from sculptjax.io.meshes import load_mesh

    return voxelize(load_mesh(path), resolution=int(getattr(options, "voxel_resolution", 128)))


MESH_LOADER = FieldLoader("mesh (voxel route)", _is_mesh, _load_mesh_field)


def field_loaders(extra_modules: Sequence[str] = ()) -> Tuple[FieldLoader, ...]:
    """Loaders in priority order: hooks found in ``sculptjax.nerf`` and ``extra_modules``, then meshes."""
    found = []
    for name in tuple(_HOOK_MODULES) + tuple(extra_modules):
        try:
            mod = importlib.import_module(name)
        except ImportError:
            continue
        hook = getattr(mod, "FIELD_LOADER", None)
        if hook is not None:
            found.append(FieldLoader(*hook))
    return tuple(found) + (MESH_LOADER,)


def load_field(path, options=None, *, extra_modules: Sequence[str] = ()) -> Tuple[Field, str]:
    """The Field stored at ``path`` and the name of the loader that read it."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p} does not exist; give a mesh file ({', '.join(MESH_SUFFIXES)}) or a field checkpoint")
    loaders = field_loaders(extra_modules)
    for loader in loaders:
        if loader.can_load(p):
            return loader.load(p, options), loader.name
    raise InputError(f"no field loader reads {p}: expected a mesh file ({', '.join(MESH_SUFFIXES)})"
                     + ("" if len(loaders) > 1 else " (NeRF checkpoints need the sculptjax.nerf field loader)"))
