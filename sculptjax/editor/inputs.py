"""What the editor opens: a mesh file, or a run folder (``sculptjax demo`` / ``sculpt`` output)
with its mesh and skeleton found by name; and the skeleton JSON beside it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple, Optional

from sculptjax.core.mesh import Mesh
from sculptjax.core.skeleton import Skeleton
from sculptjax.errors import InputError
from sculptjax.io.meshes import load_mesh

__all__ = ["EditorInputs", "RUN_DIR_MESHES", "MAX_TEXT_BYTES", "read_text_file", "find_run_mesh", "load_skeleton",
           "load_inputs"]

# Where the mesh of a run folder lies, first match wins: the demo's asset, a sculpt run's
# reconstruction, a reconstruct run's export.
RUN_DIR_MESHES = ("asset/creature.glb", "asset/creature.obj", "reconstruct/mesh/reconstruction.glb",
                  "mesh/reconstruction.glb", "reconstruction.glb")
MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".ply")
# An edit YAML or a skeleton JSON is a few kB; a file far larger is not one (and is not read).
MAX_TEXT_BYTES = 16 * 2**20


class EditorInputs(NamedTuple):
    mesh: Mesh
    skeleton: Optional[Skeleton]
    mesh_path: Path
    skeleton_path: Optional[Path]


def find_run_mesh(run_dir: Path) -> Path:
    """The mesh file of a run folder (see RUN_DIR_MESHES), or its only mesh file."""
    for rel in RUN_DIR_MESHES:
        if (run_dir / rel).is_file():
            return run_dir / rel
    found = sorted(p for p in run_dir.rglob("*") if p.suffix.lower() in MESH_SUFFIXES and p.is_file())
    if len(found) == 1:
        return found[0]
    if not found:
        raise InputError(f"{run_dir} holds no mesh file ({', '.join(MESH_SUFFIXES)}); give a mesh path")
    raise InputError(f"{run_dir} holds {len(found)} mesh files ({', '.join(str(p) for p in found[:4])}, ...); "
                     "give the one to edit")


def read_text_file(path, what: str) -> str:
    """The UTF-8 text of ``what`` (e.g. "edit spec") at ``path``; InputError naming it when it is
    missing, a folder, unreadable, larger than MAX_TEXT_BYTES, or not UTF-8 text."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{what} {p} is a folder; give a file")
    if not p.is_file():
        raise InputError(f"{what} {p} does not exist")
    try:
        with open(p, "rb") as f:
            data = f.read(MAX_TEXT_BYTES + 1)
    except OSError as e:
        raise InputError(f"cannot read {what} {p}: {e.strerror or e}") from None
    if len(data) > MAX_TEXT_BYTES:
        raise InputError(f"{what} {p} is larger than {MAX_TEXT_BYTES // 2**20} MiB: not a text file of that kind")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputError(f"{what} {p} is not UTF-8 text (byte {e.start} is not; an image or a binary "
                         "file?): give the text file itself") from None


def load_skeleton(path) -> Skeleton:
    """Read a skeleton JSON (names, parents, rest_transforms) as ``Skeleton.from_dict`` does."""
    p = Path(path)
    text = read_text_file(p, "skeleton file")
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"skeleton file {p} is not valid JSON: {e}") from None
    return Skeleton.from_dict(d, source=f"skeleton file {p}")


def load_inputs(path, skeleton=None) -> EditorInputs:
    """Mesh and skeleton for the editor; a run folder's ``skeleton.json`` beside its mesh is used
    when no skeleton is named."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p} does not exist: give a mesh file or a run folder")
    mesh_path = find_run_mesh(p) if p.is_dir() else p
    mesh = load_mesh(mesh_path)
    if mesh.num_faces == 0:
        raise InputError(f"{mesh_path} has no faces: the editor needs a triangle mesh")
    sk_path = Path(skeleton) if skeleton is not None else None
    if sk_path is None:
        beside = [mesh_path.parent / "skeleton.json"] + ([p / "skeleton.json"] if p.is_dir() else [])
        sk_path = next((b for b in beside if b.is_file()), None)
    sk = load_skeleton(sk_path) if sk_path is not None else None
    return EditorInputs(mesh, sk, mesh_path, sk_path)
