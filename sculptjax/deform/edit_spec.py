"""YAML edit specs: parse (with line numbers for every error) and apply to a mesh.

A spec is a list of operations, applied in order (top level ``edits: [...]`` or a bare list), plus
an optional ``camera: {elevation, azimuth, distance, fovy}`` (degrees / world units, default the
official reference view 0, 0, 3.8, 20) that camera-frame edits and the coarse render use:

    - {op: pose, joint: left_elbow, rotate_deg: [0, 0, 45]}        # Euler XYZ degrees, joint frame
    - {op: rotate, axis: z, degrees: 42, frame: world}              # about the object's centroid
    - {op: translate, by: [0, 0.05, 0], frame: world}
    - {op: scale, factor: 1.2}
    - {op: carve, mold: star, at: [0.2, 0, 0.6], size: 0.1, depth: 0.3, axis: camera}
    - {op: drag, handles: [10, 11], by: [0, 0, 0.1], fixed: [0, 1], max_iters: 10}   # ARAP
    - {op: drag, handles: {near: [0, 0, 0.5], radius: 0.05}, by: [0, 0, 0.1],
       fixed: [{near: [0, 0.1, -0.5], radius: 0.08}]}              # vertices selected by region
    - {op: cage, move: [{vertex: 3, by: [0, 0, 0.2]}], offset: 0.05}                  # MVC, hull cage
    - {op: lattice, resolution: [2, 2, 2], move: [{index: [2, 2, 2], by: [0, 0, 0.2]}]}  # FFD
    - {op: add, mesh: sphere, size: 0.1, transform: {translate: [0.3, 0, 0.5], rotate_deg: [0, 0, 0], scale: 1}}

``target`` (rigid ops, default ``main``): ``main`` (the input mesh), ``last`` (the latest added
object), ``all`` or an object index. Deformations act on the main object. Errors are
``ConfigError("FILE:LINE: ...")``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import yaml

from sculptjax.core.camera import Camera
from sculptjax.core.mesh import Mesh
from sculptjax.core.scene import SceneObject
from sculptjax.core.skeleton import Skeleton
from sculptjax.errors import ConfigError

__all__ = ["EditOp", "EditSpec", "EditResult", "OPS", "parse_edit_spec", "load_edit_spec", "apply_edits",
           "spec_camera"]

_VEC3 = "vec3"
# op -> {key: (kind, required)}
OPS: Dict[str, Dict[str, Tuple[str, bool]]] = {
    "pose": {"joint": ("str", True), "rotate_deg": (_VEC3, True), "skinning": ("str", False)},
    "rotate": {"degrees": ("num", True), "axis": ("axis", False), "frame": ("str", False),
               "center": (_VEC3, False), "target": ("target", False)},
    "translate": {"by": (_VEC3, True), "frame": ("str", False), "target": ("target", False)},
    "scale": {"factor": ("num_or_vec3", True), "center": (_VEC3, False), "target": ("target", False)},
    "carve": {"mold": ("str", True), "at": (_VEC3, True), "size": ("num", False), "depth": ("num", False),
              "axis": ("axis_or_camera", False), "rotate_deg": ("num", False)},
    "drag": {"handles": ("selection", True), "targets": ("vec3s", False), "by": (_VEC3, False),
             "fixed": ("selection", False), "max_iters": ("int", False), "tol": ("num", False)},
    "cage": {"move": ("moves", True), "offset": ("num", False)},
    "lattice": {"move": ("moves", True), "resolution": ("ints", False), "padding": ("num", False)},
    "add": {"mesh": ("str", True), "size": ("num", False), "color": (_VEC3, False),
            "transform": ("transform", False), "name": ("str", False)},
}


@dataclass(frozen=True)
class EditOp:
    """One parsed operation: its name, parameters, and where it sits in the file."""

    op: str
    params: Dict[str, Any]
    line: int
    key_lines: Dict[str, int] = field(default_factory=dict)
    source: str = "<edit spec>"

    def where(self, key: Optional[str] = None) -> str:
        return f"{self.source}:{self.key_lines.get(key, self.line) if key else self.line}"

    def error(self, msg: str, key: Optional[str] = None) -> ConfigError:
        return ConfigError(f"{self.where(key)}: {self.op}: {msg}")


@dataclass(frozen=True)
class EditSpec:
    ops: Tuple[EditOp, ...]
    camera: Dict[str, float]
    source: str = "<edit spec>"
    base_dir: Optional[Path] = None


def _finite_check(value, op: EditOp, key: str):
    if isinstance(value, bool):
        return
    if isinstance(value, float) and not math.isfinite(value):
        raise op.error(f"{key} must be finite, got {value}", key)
    if isinstance(value, (list, tuple)):
        for v in value:
            _finite_check(v, op, key)
    if isinstance(value, dict):
        for k, v in value.items():
            _finite_check(v, op, key)


def _is_num(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _is_vec3(x):
    return isinstance(x, (list, tuple)) and len(x) == 3 and all(_is_num(v) for v in x)


def _check_kind(kind: str, value, op: EditOp, key: str):
    bad = lambda what: op.error(f"{key} must be {what}, got {value!r}", key)
    if kind == "str" and not isinstance(value, str):
        raise bad("a string")
    if kind == "num" and not _is_num(value):
        raise bad("a number")
    if kind == "int" and not (isinstance(value, int) and not isinstance(value, bool)):
        raise bad("an integer")
    if kind == _VEC3 and not _is_vec3(value):
        raise bad("a list of three numbers")
    if kind == "num_or_vec3" and not (_is_num(value) or _is_vec3(value)):
        raise bad("a number or a list of three numbers")
    if kind in ("axis", "axis_or_camera"):
        names = ("x", "y", "z") + (("camera",) if kind == "axis_or_camera" else ())
        if not ((isinstance(value, str) and value.lower() in names) or _is_vec3(value)):
            raise bad(f"one of {names} or a 3-vector")
    is_index = isinstance(value, int) and not isinstance(value, bool)
    if kind == "target" and not (value in ("main", "last", "all") or is_index):
        raise bad("main, last, all or an object index")
    if kind == "ints" and not (isinstance(value, list) and value and
                               all(isinstance(v, int) and not isinstance(v, bool) for v in value)):
        raise bad("a non-empty list of integers")
    if kind == "selection":
        items = value if isinstance(value, list) else [value]
        ok = bool(items) and all(
            (isinstance(v, int) and not isinstance(v, bool)) or
            (isinstance(v, dict) and set(v) == {"near", "radius"} and _is_vec3(v["near"]) and _is_num(v["radius"])
             and v["radius"] > 0) for v in items)
        if not ok:
            raise bad("vertex indices and/or regions {near: [x, y, z], radius: r}")
    if kind == "vec3s" and not (isinstance(value, list) and value and all(_is_vec3(v) for v in value)):
        raise bad("a list of [x, y, z] points")
    if kind == "moves":
        if not (isinstance(value, list) and value and all(isinstance(m, dict) for m in value)):
            raise bad("a list of {vertex|index: ..., by: [dx, dy, dz]}")
        for m in value:
            if not _is_vec3(m.get("by")):
                raise op.error(f"every move needs by: [dx, dy, dz], got {m!r}", key)
            if set(m) - {"vertex", "index", "by"}:
                raise op.error(f"unknown key(s) {sorted(set(m) - {'vertex', 'index', 'by'})} in move {m!r}", key)
    if kind == "transform":
        if not isinstance(value, dict) or set(value) - {"translate", "rotate_deg", "scale"}:
            raise bad("a mapping with translate, rotate_deg, scale")
        for k in ("translate", "rotate_deg"):
            if k in value and not _is_vec3(value[k]):
                raise op.error(f"transform.{k} must be a list of three numbers", key)
        if "scale" in value and not (_is_num(value["scale"]) and value["scale"] > 0):
            raise op.error("transform.scale must be a positive number", key)


def _check_mapping_keys(node, source: str) -> None:
    """Every mapping key of the YAML tree is a string, and no mapping repeats a key."""
    stack = [node]
    while stack:
        n = stack.pop()
        if isinstance(n, yaml.MappingNode):
            seen: Dict[str, int] = {}
            for kn, vn in n.value:
                line = kn.start_mark.line + 1
                if not (isinstance(kn, yaml.ScalarNode) and kn.tag == "tag:yaml.org,2002:str"):
                    raise ConfigError(f"{source}:{line}: key {getattr(kn, 'value', kn)!r} must be a name "
                                      "(a string), e.g. edits, camera, op")
                if kn.value in seen:
                    raise ConfigError(f"{source}:{line}: key {kn.value!r} appears twice in one mapping "
                                      f"(first at line {seen[kn.value]}); keep one")
                seen[kn.value] = line
                stack.append(vn)
        elif isinstance(n, yaml.SequenceNode):
            stack.extend(n.value)


def _parse_camera(cam_node, cam, source: str) -> Dict[str, float]:
    allowed = {"elevation", "azimuth", "distance", "fovy"}
    line = cam_node.start_mark.line + 1
    if (not isinstance(cam, dict) or set(cam) - allowed
            or not all(_is_num(v) and math.isfinite(v) for v in cam.values())):
        raise ConfigError(f"{source}:{line}: camera must map {sorted(allowed)} to finite numbers")
    key_lines = {kn.value: kn.start_mark.line + 1 for kn, _ in cam_node.value}
    if "distance" in cam and not cam["distance"] > 0:
        raise ConfigError(f"{source}:{key_lines['distance']}: camera distance must be positive, got {cam['distance']}")
    if "fovy" in cam and not 0 < cam["fovy"] < 180:
        raise ConfigError(f"{source}:{key_lines['fovy']}: camera fovy must be in (0, 180) degrees, got {cam['fovy']}")
    return {k: float(v) for k, v in cam.items()}


def parse_edit_spec(text: str, source: str = "<edit spec>", base_dir=None, *, allow_empty: bool = False) -> EditSpec:
    """Parse YAML text into an EditSpec; every error names ``source:line``.

    A spec must list at least one edit (a spec that does nothing is a user error);
    ``allow_empty`` accepts ``edits: []``, the editor's document before its first edit."""
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        if root is not None:
            _check_mapping_keys(root, source)
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = mark.line + 1 if mark is not None else "?"
        raise ConfigError(f"{source}:{line}: invalid YAML: {getattr(e, 'problem', e)}") from None
    if root is None:
        raise ConfigError(f"{source}:1: the edit spec is empty; list operations under edits:, "
                          "e.g. edits: [{op: rotate, degrees: 42}]")
    camera: Dict[str, float] = {}
    ops_node, ops_data = root, data
    if isinstance(data, dict):
        unknown = set(data) - {"edits", "camera"}
        if unknown:
            k = sorted(unknown)[0]
            line = next(kn.start_mark.line + 1 for kn, _ in root.value if kn.value == k)
            raise ConfigError(f"{source}:{line}: unknown top-level key {k!r}; use edits and camera")
        if "edits" not in data:
            raise ConfigError(f"{source}:1: the spec needs an 'edits:' list")
        ops_node = next(vn for kn, vn in root.value if kn.value == "edits")
        ops_data = data["edits"]
        if "camera" in data:
            cam_node = next(vn for kn, vn in root.value if kn.value == "camera")
            camera = _parse_camera(cam_node, data["camera"], source)
    if not isinstance(ops_data, list) or (not ops_data and not allow_empty):
        line = ops_node.start_mark.line + 1
        raise ConfigError(f"{source}:{line}: edits must be a non-empty list of operations like "
                          "{op: rotate, degrees: 42}")
    ops = []
    for item, node in zip(ops_data, ops_node.value if ops_node is not None else []):
        line = node.start_mark.line + 1
        if not isinstance(item, dict):
            raise ConfigError(f"{source}:{line}: each edit must be a mapping with an 'op' key, got {item!r}")
        key_lines = {kn.value: kn.start_mark.line + 1 for kn, _ in node.value}
        name = item.get("op")
        if name not in OPS:
            raise ConfigError(f"{source}:{key_lines.get('op', line)}: unknown op {name!r}; known ops: "
                              f"{', '.join(OPS)}")
        params = {k: v for k, v in item.items() if k != "op"}
        op = EditOp(name, params, line, key_lines, source)
        schema = OPS[name]
        for k in params:
            if k not in schema:
                raise op.error(f"unknown key {k!r}; {name} takes {', '.join(schema)}", k)
        for k, (kind, required) in schema.items():
            if k not in params:
                if required:
                    raise op.error(f"missing required key {k!r}")
                continue
            _finite_check(params[k], op, k)
            _check_kind(kind, params[k], op, k)
        if name in ("rotate", "translate") and params.get("frame", "world") not in ("world", "camera"):
            raise op.error(f"frame must be world or camera, got {params['frame']!r}", "frame")
        if name == "drag" and ("targets" in params) == ("by" in params):
            raise op.error("give exactly one of targets (one point per handle) or by (one offset for all)")
        if name == "drag" and "targets" in params and (
                not isinstance(params["handles"], list) or
                not all(isinstance(h, int) for h in params["handles"]) or
                len(params["targets"]) != len(params["handles"])):
            raise op.error("targets need one point per handle, with handles given as vertex indices", "targets")
        if name == "pose" and params.get("skinning", "lbs") not in ("lbs", "dqs"):
            raise op.error("skinning must be lbs or dqs", "skinning")
        for k in ("size", "depth", "offset", "padding"):
            if k in params and params[k] <= 0:
                raise op.error(f"{k} must be positive, got {params[k]}", k)
        ops.append(op)
    return EditSpec(tuple(ops), camera, source, Path(base_dir) if base_dir is not None else None)


def load_edit_spec(path) -> EditSpec:
    """Read and parse an edit-spec YAML file (paths inside it are relative to its folder)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"edit spec {p} does not exist")
    return parse_edit_spec(p.read_text(), source=str(p), base_dir=p.parent)


def spec_camera(spec: EditSpec, size: int = 512) -> Camera:
    """The spec's camera (default: the official reference view) at ``size`` x ``size`` pixels."""
    c = {"elevation": 0.0, "azimuth": 0.0, "distance": 3.8, "fovy": 20.0, **spec.camera}
    return Camera.from_spherical(c["elevation"], c["azimuth"], c["distance"], c["fovy"], width=size)


@dataclass
class EditResult:
    """objects: the edited scene objects (the main one first); skeleton: the main object's
    skeleton moved with it (None if none was given); log: one line per applied op."""

    objects: Tuple[SceneObject, ...]
    skeleton: Optional[Skeleton]
    log: List[str]

    @property
    def mesh(self) -> Mesh:
        """All objects merged into one world-space mesh (packed texture atlas)."""
        from sculptjax.deform.compose import merge_meshes

        return merge_meshes(self.objects)


def apply_edits(spec: EditSpec, mesh: Mesh, *, skeleton: Optional[Skeleton] = None,
                camera: Optional[Camera] = None) -> EditResult:
    """Apply every op of ``spec`` in order to ``mesh`` (and its skeleton, for pose ops): the
    function of ``make_edit_fn`` at the spec's own numbers, with one log line per op."""
    from sculptjax.deform.edit_fn import build_edit_program

    return build_edit_program(spec, mesh, skeleton=skeleton, camera=camera).reference
