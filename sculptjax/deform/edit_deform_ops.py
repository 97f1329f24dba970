"""Builders of the deforming ops (pose, drag, cage, lattice), carving and addition (see
``edit_ops`` for the builder contract).

What a builder fixes from the reference state: pose the bone-heat weights (a property of the
rig, like a selection); drag the handle and fixed vertex ids and the ARAP connectivity
(``arap_layout``: its rest shape is the traced input, so a drag after a pose follows the pose);
cage the hull's connectivity and which mesh vertices are its corners (its rest positions follow
the traced mesh); lattice its resolution (the box follows the traced mesh); carve everything
(manifold3d on the host: the traced program starts after the last carve); add the added mesh.
"""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np

from sculptjax.core.arrays import device_array
from sculptjax.core.skeleton import Skeleton
from sculptjax.deform.edit_ops import BuildContext, EditState, Step, bake_main, replace_main
from sculptjax.deform.rotations import euler_to_matrix
from sculptjax.errors import InputError

__all__ = ["DEFORM_BUILDERS"]


def build_pose(ctx: BuildContext, ops, ref: EditState) -> Step:
    """Consecutive pose ops: one pose, one set of bone-heat weights, LBS or DQS."""
    from sculptjax.deform.dual_quaternion import dual_quaternion_skinning
    from sculptjax.deform.fk import forward_kinematics
    from sculptjax.deform.lbs import lbs
    from sculptjax.deform.skinning_weights import bone_heat_weights

    first = ops[0]
    if ctx.skeleton is None:
        raise first.error("a pose edit needs a skeleton (pass --skeleton FILE.json, or use the demo asset)")
    names, parents = ctx.skeleton.names, ctx.skeleton.parents
    idx, skinning = [], "lbs"
    for op in ops:
        if op.params["joint"] not in names:
            raise op.error(f"unknown joint {op.params['joint']!r}; this skeleton has {', '.join(names)}", "joint")
        idx.append(names.index(op.params["joint"]))
        skinning = op.params.get("skinning", skinning)
    _, v_ref = bake_main(ref)
    sk_ref = Skeleton.create(names, parents, rest_transforms=np.asarray(ref.joints, np.float32))
    W = device_array(bone_heat_weights(np.asarray(v_ref), np.asarray(ctx.meshes[0].faces), sk_ref), ctx.dtype)
    skin = dual_quaternion_skinning if skinning == "dqs" else lbs
    J = len(names)

    def apply(st: EditState, prm):
        st, v = bake_main(st)
        R = jnp.tile(jnp.eye(3, dtype=v.dtype), (J, 1, 1))
        for j, p in zip(idx, prm):
            R = R.at[j].set(euler_to_matrix(p["rotate_deg"]) @ R[j])
        G, M = forward_kinematics(Skeleton(st.joints, names, parents), R, rotation_format="matrix")
        return EditState((skin(v, W, M),) + st.vertices[1:], st.transforms, G), {}

    line = ("pose " + ", ".join(f"{o.params['joint']} {o.params['rotate_deg']}" for o in ops)
            + f" ({skinning}, bone-heat weights)")
    return Step(apply, lambda info: line)


def _selection(op, key, V):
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
    ids = np.asarray(out, np.int64)
    return np.unique(ids) if any(isinstance(i, dict) for i in items) else ids


def build_drag(ctx: BuildContext, ops, ref: EditState) -> Step:
    """ARAP drag: handles to targets (or by an offset), fixed vertices held where they are."""
    from sculptjax.deform.arap import arap_solve
    from sculptjax.deform.arap_layout import arap_data_at, arap_layout

    op = ops[0]
    _, v_ref = bake_main(ref)
    V = np.asarray(v_ref, np.float64)
    h = _selection(op, "handles", V)
    if len(np.unique(h)) != len(h):
        raise op.error("handles list a vertex twice", "handles")
    fixed = _selection(op, "fixed", V) if "fixed" in op.params else np.zeros(0, np.int64)
    if np.intersect1d(h, fixed).size:
        raise op.error(f"vertices {np.intersect1d(h, fixed).tolist()} are both handles and fixed", "fixed")
    layout = arap_layout(len(V), np.asarray(ctx.meshes[0].faces), np.concatenate([h, fixed]))
    max_iters, tol = int(op.params.get("max_iters", 10)), float(op.params.get("tol", 1e-6))
    h_j, fixed_j = device_array(h, jnp.int32), device_array(fixed, jnp.int32)

    def apply(st: EditState, prm):
        p = prm[0]
        st, v = bake_main(st)
        tgt = p["targets"] if "targets" in p else v[h_j] + p["by"]
        res = arap_solve(arap_data_at(layout, v), jnp.concatenate([tgt, v[fixed_j]]), max_iters=max_iters, tol=tol)
        return replace_main(st, res.vertices), {"iterations": res.iterations, "energy": res.energy}

    log = lambda info: (f"drag {len(h)} handles ({len(fixed)} fixed): ARAP {int(info['iterations'])} "  # noqa: E731
                        f"iterations, energy {float(info['energy']):.4g}")
    return Step(apply, log)


def _hull_corners(V: np.ndarray, faces: np.ndarray):
    """The convex hull as (mesh vertex id of each hull vertex, hull faces, outward)."""
    import trimesh
    from scipy.spatial import cKDTree

    hull = trimesh.Trimesh(V, faces, process=False).convex_hull
    dist, ids = cKDTree(V).query(np.asarray(hull.vertices))
    if np.max(dist, initial=0.0) > 1e-9 * max(1.0, float(np.abs(V).max())):
        raise InputError("the mesh's convex hull has a corner that is no mesh vertex; weld or clean the mesh")
    return ids.astype(np.int32), np.asarray(hull.faces, np.int32)


def build_cage(ctx: BuildContext, ops, ref: EditState) -> Step:
    """Mean value coordinates w.r.t. the mesh's convex hull pushed out by ``offset``."""
    from sculptjax.deform.cage import cage_deform, mean_value_coordinates

    op = ops[0]
    _, v_ref = bake_main(ref)
    corner_ids, hull_faces = _hull_corners(np.asarray(v_ref, np.float64), np.asarray(ctx.meshes[0].faces))
    moved_ids = []
    for m in op.params["move"]:
        if "vertex" not in m:
            raise op.error(f"a cage move needs vertex: INDEX, got {m!r}", "move")
        k = m["vertex"]
        if not (isinstance(k, int) and 0 <= k < len(corner_ids)):
            raise op.error(f"cage vertex {k!r} is out of range: the hull cage has vertices 0..{len(corner_ids) - 1}",
                           "move")
        moved_ids.append(k)
    off = float(op.params.get("offset", 0.05))
    corner_j, hull_j = device_array(corner_ids), device_array(hull_faces)

    def apply(st: EditState, prm):
        st, v = bake_main(st)
        hv = v[corner_j]
        d = hv - v.mean(0)
        cv = hv + off * d / jnp.linalg.norm(d, axis=1, keepdims=True)
        moved = cv
        for k, m in zip(moved_ids, prm[0]["move"]):
            moved = moved.at[k].add(m["by"])
        return replace_main(st, cage_deform(mean_value_coordinates(v, cv, hull_j), moved)), {}

    line = f"cage: {len(moved_ids)} of {len(corner_ids)} hull-cage vertices moved (mean value coordinates)"
    return Step(apply, lambda info: line)


def build_lattice(ctx: BuildContext, ops, ref: EditState) -> Step:
    """Bernstein FFD over the mesh's padded bounding box."""
    from sculptjax.deform.lattice import ffd, lattice_rest

    op = ops[0]
    res = tuple(op.params.get("resolution", [2, 2, 2]))
    if len(res) != 3 or min(res) < 1:
        raise op.error(f"resolution must be three degrees >= 1, got {list(res)}", "resolution")
    idxs = []
    for m in op.params["move"]:
        idx = m.get("index")
        in_range = isinstance(idx, list) and len(idx) == 3 and all(isinstance(i, int) and 0 <= i <= r
                                                                  for i, r in zip(idx, res))
        if not in_range:
            raise op.error(f"lattice index {idx!r} must be [i, j, k] within 0..{list(res)}", "move")
        idxs.append(tuple(idx))
    pad = float(op.params.get("padding", 0.02))

    def apply(st: EditState, prm):
        st, v = bake_main(st)
        lo, hi = v.min(0) - pad, v.max(0) + pad
        P = lattice_rest(lo, hi, res, dtype=v.dtype)
        for idx, m in zip(idxs, prm[0]["move"]):
            P = P.at[idx].add(m["by"])
        return replace_main(st, ffd(v, P, lo, hi)), {}

    line = f"lattice {list(res)}: {len(idxs)} control points moved (FFD)"
    return Step(apply, lambda info: line)


def _resolve(ctx: BuildContext, op, key):
    p = Path(op.params[key])
    if not p.is_absolute() and ctx.base_dir is not None:
        p = ctx.base_dir / p
    if not p.is_file():
        raise op.error(f"{op.params[key]!r} is neither a built-in name nor a file ({p} not found)", key)
    return p


def _mold_frame(ctx: BuildContext, op) -> np.ndarray:
    """4x4 placing the mold: z along the carving axis, at ``at``, turned by ``rotate_deg``."""
    from sculptjax.deform.rigid import axis_vector

    at = np.asarray(op.params["at"], np.float64)
    ax = op.params.get("axis", "camera")
    if ax == "camera":
        d = np.asarray(ctx.camera.position, np.float64) - at
        z = d / np.linalg.norm(d)
    else:
        z = np.asarray(axis_vector(ax), np.float64)
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    if "rotate_deg" in op.params:
        a = np.radians(float(op.params["rotate_deg"]))
        T[:3, :3] = T[:3, :3] @ np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    T[:3, 3] = at
    return T


def build_carve(ctx: BuildContext, ops, ref: EditState) -> Step:
    """Boolean difference on the host: computed here, once; the step returns its result."""
    from sculptjax.deform.carve import MOLDS, carve as carve_fn, mold_mesh

    op = ops[0]
    _, v_ref = bake_main(ref)
    mesh = ctx.meshes[0].replace(vertices=jnp.asarray(v_ref, jnp.float32))
    T = _mold_frame(ctx, op)
    size, depth = float(op.params.get("size", 0.1)), float(op.params.get("depth", 0.3))
    name = op.params["mold"]
    if name in MOLDS:
        out = carve_fn(mesh, mold_mesh(name, size, depth, T))
    else:
        from sculptjax.io.meshes import load_mesh

        out = carve_fn(mesh, load_mesh(_resolve(ctx, op, "mold")), transform=T @ np.diag([size, size, size, 1.0]))
    ctx.meshes[0] = out
    carved = jnp.asarray(out.vertices, ctx.dtype)

    def apply(st: EditState, prm):
        st, _ = bake_main(st)
        return replace_main(st, carved), {}

    line = (f"carve {name} (size {size}, depth {depth}) at {T[:3, 3].tolist()}: "
            f"{mesh.num_faces} -> {out.num_faces} faces")
    return Step(apply, lambda info: line)


def build_add(ctx: BuildContext, ops, ref: EditState) -> Step:
    """A primitive or a mesh file as a new object under T = [R(rotate_deg) * scale | translate]."""
    from sculptjax.deform.compose import PRIMITIVES, primitive_mesh

    op = ops[0]
    src = op.params["mesh"]
    if src in PRIMITIVES:
        m = primitive_mesh(src, float(op.params.get("size", 0.1)), op.params.get("color", (0.8, 0.3, 0.2)))
    else:
        from sculptjax.io.meshes import load_mesh

        m = load_mesh(_resolve(ctx, op, "mesh"))
    k = len(ctx.meshes)
    ctx.meshes.append(m)
    ctx.names.append(op.params.get("name", f"added{k}"))
    verts = jnp.asarray(m.vertices, ctx.dtype)

    def apply(st: EditState, prm):
        t = prm[0]["transform"]
        T = jnp.eye(4, dtype=verts.dtype).at[:3, :3].set(euler_to_matrix(t["rotate_deg"]) * t["scale"])
        T = T.at[:3, 3].set(t["translate"])
        return EditState(st.vertices + (verts,), st.transforms + (T,), st.joints), {}

    at = np.asarray(op.params.get("transform", {}).get("translate", [0.0, 0.0, 0.0]), np.float64).tolist()
    return Step(apply, lambda info: f"add {src} as object {k} at {at}")


DEFORM_BUILDERS = {"pose": build_pose, "drag": build_drag, "cage": build_cage, "lattice": build_lattice,
                   "carve": build_carve, "add": build_add}
