"""Write an extracted, textured mesh as OBJ + MTL + PNG and as GLB (via ``sculptjax.io.meshes``).

Both formats keep the per-corner UVs and the texture; ``trimesh.load`` reads them back with UVs
and the image intact (tests/extract/test_export.py checks the round trip). Files are written
atomically (temporary name, then rename).
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict, Sequence

from sculptjax.core.mesh import Mesh
from sculptjax.errors import InputError
from sculptjax.io.atomic import ensure_writable_dir
from sculptjax.io.meshes import save_mesh

__all__ = ["export_mesh", "check_export_options"]

_KNOWN = ("obj", "glb", "gltf", "ply")


def check_export_options(name: str, formats: Sequence[str]) -> None:
    """InputError unless ``name`` is a plain file stem and ``formats`` a non-empty list of known ones."""
    bad = [f for f in formats if f not in _KNOWN]
    if bad:
        raise InputError(f"unknown export format(s) {bad}; choose from {list(_KNOWN)}")
    if not formats:
        raise InputError(f"no export format given; choose from {list(_KNOWN)}")
    if not name or "/" in name or "\\" in name or name.startswith("."):
        raise InputError(f"export name must be a plain file stem, got {name!r}")


def export_mesh(mesh: Mesh, out_dir, *, name: str = "mesh", formats: Sequence[str] = ("obj", "glb")) -> Dict[str, str]:
    """Write ``mesh`` to ``out_dir/name.<fmt>`` for each format -> {format: path}.

    OBJ also writes ``name.mtl`` and the texture PNG beside it. A textured mesh needs UVs
    (``uv_atlas``) and a texture (``bake_texture``); an untextured one is written as geometry.
    """
    check_export_options(name, formats)
    out = ensure_writable_dir(out_dir)
    written = {}
    for fmt in formats:
        written[fmt] = str(save_mesh(mesh, Path(out) / f"{name}.{fmt}"))
    return written
