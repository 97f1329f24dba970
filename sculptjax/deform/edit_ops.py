"""The implementations behind ``apply_edits``: one function per edit-spec op, on an edit ``State``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional

import jax.numpy as jnp
import numpy as np

from sculptjax.core.camera import Camera
from sculptjax.core.scene import SceneObject
from sculptjax.core.skeleton import Skeleton
from sculptjax.deform.rotations import euler_to_matrix
from sculptjax.errors import ConfigError


@dataclass
class State:
    objects: List[SceneObject]
    skeleton: Optional[Skeleton]
    camera: Camera
    base_dir: Optional[Path]
    log: List[str] = field(default_factory=list)


# ------------------------------------------------------------------ helpers
def _targets(state: State, op) -> List[int]:
    t = op.params.get("target", "main")
    n = len(state.objects)
    if t == "main":
        return [0]
    if t == "last":
        return [n - 1]
    if t == "all":
        return list(range(n))
    if not 0 <= t < n:
        raise op.error(f"target {t} is out of range: the scene has objects 0..{n - 1}", "target")
    return [t]


def _bake_main(state: State):
    """Put the main object's transform into its vertices (deformations work in world space)."""
    o = state.objects[0]
    if not bool(jnp.allclose(o.transform, jnp.eye(4))):
        state.objects[0] = SceneObject(o.world_mesh(), jnp.eye(4, dtype=jnp.float32), o.name)
    return state.objects[0].mesh


def _move_skeleton(state: State, T):
    """Carry the skeleton along with a rigid/similarity transform of the main object."""
    if state.skeleton is None:
        return
    T = np.asarray(T, np.float64)
    U, _, Vt = np.linalg.svd(T[:3, :3])
    R = U @ Vt  # rotation part (scale removed), keeps joint frames rigid
    rest = np.asarray(state.skeleton.rest_transforms, np.float64)
    new = rest.copy()
    new[:, :3, :3] = R @ rest[:, :3, :3]
    new[:, :3, 3] = rest[:, :3, 3] @ T[:3, :3].T + T[:3, 3]
    state.skeleton = Skeleton.create(state.skeleton.names, state.skeleton.parents, rest_transforms=new)


def _set_main_vertices(state: State, v):
    o = state.objects[0]
    state.objects[0] = SceneObject(o.mesh.replace(vertices=jnp.asarray(v, jnp.float32)), o.transform, o.name)


def _rigid(state: State, op, make_T):
    from sculptjax.deform.rigid import surface_centroid

    for k in _targets(state, op):
        o = state.objects[k]
        wm = o.world_mesh()
        c = op.params.get("center")
        c = surface_centroid(wm.vertices, wm.faces) if c is None else jnp.asarray(c, jnp.float32)
        T = make_T(c)
        state.objects[k] = SceneObject(o.mesh, T @ o.transform, o.name)
        if k == 0:
            _move_skeleton(state, T)


# ------------------------------------------------------------------ ops
def rotate(state: State, op):
    from sculptjax.deform.rigid import rotation_transform

    cam = state.camera if op.params.get("frame", "world") == "camera" else None
    axis = op.params.get("axis", "z")
    _rigid(state, op, lambda c: rotation_transform(axis, float(op.params["degrees"]), c, camera=cam))
    state.log.append(f"rotate {op.params['degrees']} deg about {op.params.get('frame', 'world')} axis {axis}")


def translate(state: State, op):
    from sculptjax.deform.rigid import translation_transform

    by = jnp.asarray(op.params["by"], jnp.float32)
    if op.params.get("frame", "world") == "camera":
        by = state.camera.world_to_camera[:3, :3].T @ by
    _rigid(state, op, lambda c: translation_transform(by))
    state.log.append(f"translate by {np.round(np.asarray(by), 6).tolist()} (world)")


def scale(state: State, op):
    from sculptjax.deform.rigid import scale_transform

    f = op.params["factor"]
    if np.any(np.asarray(f, np.float64) <= 0):
        raise op.error(f"factor must be positive, got {f}", "factor")
    _rigid(state, op, lambda c: scale_transform(f, c))
    state.log.append(f"scale by {f}")


def pose(state: State, ops):
    from sculptjax.deform.dual_quaternion import dual_quaternion_skinning
    from sculptjax.deform.fk import forward_kinematics
    from sculptjax.deform.lbs import lbs
    from sculptjax.deform.skinning_weights import bone_heat_weights

    first = ops[0]
    if state.skeleton is None:
        raise first.error("a pose edit needs a skeleton (pass --skeleton FILE.json, or use the demo asset)")
    sk = state.skeleton
    J = sk.num_joints
    R = np.tile(np.eye(3), (J, 1, 1))
    skinning = "lbs"
    for op in ops:
        name = op.params["joint"]
        if name not in sk.names:
            raise op.error(f"unknown joint {name!r}; this skeleton has {', '.join(sk.names)}", "joint")
        j = sk.names.index(name)
        R[j] = np.asarray(euler_to_matrix(jnp.asarray(op.params["rotate_deg"], jnp.float32)), np.float64) @ R[j]
        skinning = op.params.get("skinning", skinning)
    mesh = _bake_main(state)
    W = jnp.asarray(bone_heat_weights(np.asarray(mesh.vertices), np.asarray(mesh.faces), sk))
    G, M = forward_kinematics(sk, jnp.asarray(R, jnp.float32), rotation_format="matrix")
    skin = dual_quaternion_skinning if skinning == "dqs" else lbs
    _set_main_vertices(state, skin(mesh.vertices, W, M))
    state.skeleton = Skeleton.create(sk.names, sk.parents, rest_transforms=np.asarray(G))
    state.log.append("pose " + ", ".join(f"{o.params['joint']} {o.params['rotate_deg']}" for o in ops)
                     + f" ({skinning}, bone-heat weights)")


def _handles(op, key, V):
    """Vertex indices from a selection: integers and/or regions {near: [x, y, z], radius: r}."""
    n = len(V)
    items = op.params[key] if isinstance(op.params[key], list) else [op.params[key]]
    out = []
    for it in items:
        if isinstance(it, dict):
            d = np.linalg.norm(V - np.asarray(it["near"], np.float64), axis=1)
            sel = np.nonzero(d <= float(it["radius"]))[0]
            if sel.size == 0:
                raise op.error(f"no vertex lies within {it['radius']} of {it['near']} "
                               f"(nearest is {float(d.min()):.3g} away)", key)
            out.extend(sel.tolist())
        else:
            if not 0 <= it < n:
                raise op.error(f"vertex {it} is out of range: the mesh has vertices 0..{n - 1}", key)
            out.append(int(it))
    return np.unique(np.asarray(out, np.int64)) if any(isinstance(i, dict) for i in items) else np.asarray(out, np.int64)


def drag(state: State, op):
    from sculptjax.deform.arap import arap

    mesh = _bake_main(state)
    V = np.asarray(mesh.vertices)
    n = len(V)
    h = _handles(op, "handles", V)
    if len(np.unique(h)) != len(h):
        raise op.error("handles list a vertex twice", "handles")
    fixed = _handles(op, "fixed", V) if "fixed" in op.params else np.zeros(0, np.int64)
    if np.intersect1d(h, fixed).size:
        raise op.error(f"vertices {np.intersect1d(h, fixed).tolist()} are both handles and fixed", "fixed")
    tgt = (np.asarray(op.params["targets"], np.float64) if "targets" in op.params
           else V[h] + np.asarray(op.params["by"], np.float64))
    ids = np.concatenate([h, fixed]).astype(np.int32)
    targets = np.concatenate([tgt, V[fixed]]).astype(np.float32)
    res = arap(mesh.vertices, mesh.faces, ids, jnp.asarray(targets), max_iters=int(op.params.get("max_iters", 10)),
               tol=float(op.params.get("tol", 1e-6)))
    _set_main_vertices(state, res.vertices)
    state.log.append(f"drag {len(h)} handles ({len(fixed)} fixed): ARAP {int(res.iterations)} iterations, "
                     f"energy {float(res.energy):.4g}")


def cage(state: State, op):
    import trimesh

    from sculptjax.deform.cage import cage_deform, mean_value_coordinates

    mesh = _bake_main(state)
    V = np.asarray(mesh.vertices, np.float64)
    hull = trimesh.Trimesh(V, np.asarray(mesh.faces), process=False).convex_hull
    c = V.mean(0)
    off = float(op.params.get("offset", 0.05))
    cv = hull.vertices + off * (hull.vertices - c) / np.linalg.norm(hull.vertices - c, axis=1, keepdims=True)
    moved = cv.copy()
    for m in op.params["move"]:
        if "vertex" not in m:
            raise op.error(f"a cage move needs vertex: INDEX, got {m!r}", "move")
        k = m["vertex"]
        if not (isinstance(k, int) and 0 <= k < len(cv)):
            raise op.error(f"cage vertex {k!r} is out of range: the hull cage has vertices 0..{len(cv) - 1}", "move")
        moved[k] += np.asarray(m["by"], np.float64)
    W = mean_value_coordinates(mesh.vertices, jnp.asarray(cv, jnp.float32), jnp.asarray(hull.faces, jnp.int32))
    _set_main_vertices(state, cage_deform(W, jnp.asarray(moved, jnp.float32)))
    state.log.append(f"cage: {len(op.params['move'])} of {len(cv)} hull-cage vertices moved (mean value coordinates)")


def lattice(state: State, op):
    from sculptjax.deform.lattice import ffd, lattice_rest

    mesh = _bake_main(state)
    res = tuple(op.params.get("resolution", [2, 2, 2]))
    if len(res) != 3 or min(res) < 1:
        raise op.error(f"resolution must be three degrees >= 1, got {list(res)}", "resolution")
    V = mesh.vertices
    pad = float(op.params.get("padding", 0.02))
    lo, hi = V.min(0) - pad, V.max(0) + pad
    P = lattice_rest(lo, hi, res)
    for m in op.params["move"]:
        idx = m.get("index")
        if not (isinstance(idx, list) and len(idx) == 3 and all(isinstance(i, int) and 0 <= i <= r for i, r in zip(idx, res))):
            raise op.error(f"lattice index {idx!r} must be [i, j, k] within 0..{list(res)}", "move")
        P = P.at[tuple(idx)].add(jnp.asarray(m["by"], jnp.float32))
    _set_main_vertices(state, ffd(V, P, lo, hi))
    state.log.append(f"lattice {list(res)}: {len(op.params['move'])} control points moved (FFD)")


def _resolve(state: State, op, key):
    p = Path(op.params[key])
    if not p.is_absolute() and state.base_dir is not None:
        p = state.base_dir / p
    if not p.is_file():
        raise op.error(f"{op.params[key]!r} is neither a built-in name nor a file ({p} not found)", key)
    return p


def carve(state: State, op):
    from sculptjax.deform.carve import MOLDS, carve as carve_fn, mold_mesh
    from sculptjax.deform.rigid import axis_vector

    mesh = _bake_main(state)
    at = np.asarray(op.params["at"], np.float64)
    ax = op.params.get("axis", "camera")
    if ax == "camera":
        d = np.asarray(state.camera.position, np.float64) - at
        z = d / np.linalg.norm(d)
    else:
        z = np.asarray(axis_vector(ax), np.float64)
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1)
    if "rotate_deg" in op.params:
        a = np.radians(float(op.params["rotate_deg"]))
        Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        T[:3, :3] = T[:3, :3] @ Rz
    T[:3, 3] = at
    size, depth = float(op.params.get("size", 0.1)), float(op.params.get("depth", 0.3))
    name = op.params["mold"]
    if name in MOLDS:
        out = carve_fn(mesh, mold_mesh(name, size, depth, T))
    else:
        from sculptjax.io.meshes import load_mesh

        mold = load_mesh(_resolve(state, op, "mold"))
        S = np.diag([size, size, size, 1.0])
        out = carve_fn(mesh, mold, transform=T @ S)
    o = state.objects[0]
    state.objects[0] = SceneObject(out, o.transform, o.name)
    state.log.append(f"carve {name} (size {size}, depth {depth}) at {at.tolist()}: "
                     f"{mesh.num_faces} -> {out.num_faces} faces")


def add(state: State, op):
    from sculptjax.deform.compose import PRIMITIVES, add_object, primitive_mesh

    src = op.params["mesh"]
    if src in PRIMITIVES:
        m = primitive_mesh(src, float(op.params.get("size", 0.1)), op.params.get("color", (0.8, 0.3, 0.2)))
    else:
        from sculptjax.io.meshes import load_mesh

        m = load_mesh(_resolve(state, op, "mesh"))
    t = op.params.get("transform", {})
    T = np.eye(4)
    T[:3, :3] = np.asarray(euler_to_matrix(jnp.asarray(t.get("rotate_deg", [0, 0, 0]), jnp.float32))) * float(t.get("scale", 1.0))
    T[:3, 3] = t.get("translate", [0.0, 0.0, 0.0])
    state.objects = list(add_object(state.objects, m, T, op.params.get("name", f"added{len(state.objects)}")))
    state.log.append(f"add {src} as object {len(state.objects) - 1} at {T[:3, 3].tolist()}")
