"""SculptingBench cases: a YAML case manifest, the official data layout, and the built-in suite.

A case manifest (paths relative to the manifest's folder)::

    cases:
      - name: creature_pose
        image: photo.png          # the input photo (RGB or RGBA; alpha is used as the mask)
        mask: mask.png            # optional if the image has alpha or the pipeline segments it
        background: bg.png        # optional inpainted background
        class: creature           # the DreamBooth class noun ("a photo of sks <class>")
        edit: edits/pose.yaml     # the edit spec (configs/edits format)
        category: pose            # pose | rotation | translation | composition | carving | serial_addition
        mesh: creature.glb        # optional: an existing reconstruction (skips reconstruct/extract)
        skeleton: skeleton.json   # optional: the mesh's skeleton (names, parents, rest_transforms) for pose edits

The official ``sculpting_data/`` layout (one folder per object with ``img*``, ``mask0.png``,
``mask0_resize.png``, ``bg.png`` and a shared ``data.json`` of recentring transforms) carries no
class, edit or category: ``load_official_cases`` takes them from an overlay YAML keyed by folder.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import List, Optional

import yaml

from sculptjax.errors import ConfigError, InputError

__all__ = ["Case", "CATEGORIES", "load_case_manifest", "save_case_manifest", "load_official_cases"]

CATEGORIES = ("pose", "rotation", "translation", "composition", "carving", "serial_addition")
_FIELDS = {"name", "image", "mask", "background", "class", "edit", "category", "mesh", "skeleton", "recenter"}


@dataclass(frozen=True)
class Case:
    """One benchmark case, with absolute paths."""

    name: str
    image: str
    class_name: str
    edit: str
    category: str
    mask: Optional[str] = None
    background: Optional[str] = None
    mesh: Optional[str] = None
    skeleton: Optional[str] = None
    recenter: Optional[dict] = None

    def to_dict(self) -> dict:
        d = asdict(self)
        d["class"] = d.pop("class_name")
        return {k: v for k, v in d.items() if v is not None}


def _resolve(base: Path, value, what: str, case: str) -> str:
    p = Path(value).expanduser()
    p = p if p.is_absolute() else base / p
    if not p.exists():
        raise InputError(f"case {case!r}: {what} file {p} does not exist")
    return str(p.resolve())


def _case_from_dict(d: dict, base: Path, k: int) -> Case:
    if not isinstance(d, dict):
        raise ConfigError(f"case {k} must be a mapping, got {type(d).__name__}")
    unknown = set(d) - _FIELDS
    if unknown:
        raise ConfigError(f"case {k}: unknown keys {sorted(unknown)}; allowed: {sorted(_FIELDS)}")
    name = str(d.get("name", f"case{k}"))
    for req in ("image", "class", "edit", "category"):
        if req not in d:
            raise ConfigError(f"case {name!r} lacks the key {req!r}")
    if d["category"] not in CATEGORIES:
        raise ConfigError(f"case {name!r}: category {d['category']!r} is not one of {list(CATEGORIES)}")
    opt = lambda key: _resolve(base, d[key], key, name) if d.get(key) else None
    return Case(name=name, image=_resolve(base, d["image"], "image", name), class_name=str(d["class"]),
                edit=_resolve(base, d["edit"], "edit", name), category=d["category"],
                mask=opt("mask"), background=opt("background"), mesh=opt("mesh"), skeleton=opt("skeleton"),
                recenter=d.get("recenter"))


def load_case_manifest(path) -> List[Case]:
    """Read and validate a case manifest; every named file must exist (checked before any run)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"case manifest {p} does not exist")
    try:
        data = yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"case manifest {p} is not valid YAML: {e}") from None
    items = data.get("cases") if isinstance(data, dict) else None
    if not isinstance(items, list) or not items:
        raise ConfigError(f"case manifest {p} needs a non-empty list under 'cases:'")
    cases = [_case_from_dict(d, p.parent.resolve(), k) for k, d in enumerate(items)]
    names = [c.name for c in cases]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"case manifest {p}: case names must be unique; repeated: {dup}")
    return cases


def save_case_manifest(cases: List[Case], path) -> Path:
    from sculptjax.io.atomic import atomic_path

    p = Path(path)
    with atomic_path(p) as tmp:
        tmp.write_text(yaml.safe_dump({"cases": [c.to_dict() for c in cases]}, sort_keys=False))
    return p


def load_official_cases(root, overlay) -> List[Case]:
    """Cases from a local copy of the official ``sculpting_data/`` folder plus an overlay YAML.

    The overlay maps folder name -> {class, edit, category[, mesh]} (edit/mesh relative to the
    overlay). Image: the folder's ``img.*`` (else ``mask0.png``, the RGBA cut-out); mask: the alpha
    of ``mask0.png``; background: ``bg.png``; the recentring record of ``data.json`` is kept.
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"official data folder {root} does not exist")
    ov_path = Path(overlay)
    if not ov_path.is_file():
        raise InputError(f"overlay {ov_path} does not exist (it maps each folder to class, edit, category)")
    ov = yaml.safe_load(ov_path.read_text()) or {}
    records = {}
    if (root / "data.json").is_file():
        records = json.loads((root / "data.json").read_text())
    cases = []
    for name, extra in sorted(ov.items()):
        folder = root / name
        if not folder.is_dir():
            raise InputError(f"overlay names {name!r} but {folder} does not exist")
        imgs = sorted(p for p in folder.iterdir() if p.stem.startswith("img") and p.suffix.lower() in (".png", ".jpg", ".jpeg"))
        image = imgs[0] if imgs else folder / "mask0.png"
        if not image.is_file():
            raise InputError(f"{folder} has neither img.* nor mask0.png")
        rec = next((v for k, v in records.items() if k.split("/")[0] == name), None)
        d = {"name": name, "image": str(image), "class": extra.get("class"), "category": extra.get("category"),
             "edit": str((ov_path.parent / extra["edit"]).resolve()) if "edit" in extra else None,
             "mask": str(folder / "mask0.png") if (folder / "mask0.png").is_file() else None,
             "background": str(folder / "bg.png") if (folder / "bg.png").is_file() else None,
             "mesh": str((ov_path.parent / extra["mesh"]).resolve()) if extra.get("mesh") else None,
             "recenter": rec}
        cases.append(_case_from_dict({k: v for k, v in d.items() if v is not None}, root, len(cases)))
    return cases
