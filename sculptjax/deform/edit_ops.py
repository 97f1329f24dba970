"""The ops behind ``make_edit_fn`` / ``apply_edits``: one builder per edit-spec op.

A builder runs once, on the host, with the concrete ``EditState`` the earlier ops leave at the
spec's own numbers (``ref``): it checks the op (errors name the spec line), resolves what stays
static (targets, joint indices, vertex selections, skinning weights, the ARAP layout, hull
cages, files) and returns a ``Step`` whose ``apply(state, params)`` is a pure JAX function of
the traced state and the op's numbers (``edit_params``). Rigid ops here; deformations, carving
and addition in ``edit_deform_ops``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List, NamedTuple, Optional, Tuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from sculptjax.core.camera import Camera
from sculptjax.core.mesh import Mesh
from sculptjax.core.skeleton import Skeleton
from sculptjax.deform.rigid import (apply_transform, rotation_transform, scale_transform, surface_centroid,
                                    translation_transform)

__all__ = ["EditState", "BuildContext", "Step", "bake_main", "replace_main", "RIGID_BUILDERS"]


class EditState(NamedTuple):
    """The traced state between ops.

    vertices: per object (V_k, 3) object-space positions (the main object first); transforms: per
    object (4, 4) object-to-world; joints: (J, 4, 4) rest transforms of the main object's
    skeleton as the edits moved it, or None without a skeleton.
    """

    vertices: Tuple[Float[Array, "V 3"], ...]
    transforms: Tuple[Float[Array, "4 4"], ...]
    joints: Optional[Float[Array, "J 4 4"]]


@dataclass
class BuildContext:
    """Static data of a program being built: per-object meshes (faces, UVs, texture, colours:
    their vertices are not used), names, the skeleton's structure, camera, spec folder, dtype."""

    meshes: List[Mesh]
    names: List[str]
    skeleton: Optional[Skeleton]
    camera: Camera
    base_dir: Optional[Path]
    dtype: object


class Step(NamedTuple):
    """apply(state, params) -> (state, info): traced; params is the tuple of the step's op
    dicts. log(info) -> the ``apply_edits`` log line, from concrete info."""

    apply: Callable
    log: Callable[[Dict], str]


def bake_main(st: EditState) -> Tuple[EditState, Float[Array, "V 3"]]:
    """Put the main object's transform into its vertices (deformations work in world space)."""
    v = apply_transform(st.vertices[0], st.transforms[0])
    eye = jnp.eye(4, dtype=st.transforms[0].dtype)
    return EditState((v,) + st.vertices[1:], (eye,) + st.transforms[1:], st.joints), v


def replace_main(st: EditState, v: Float[Array, "V 3"]) -> EditState:
    return EditState((v,) + st.vertices[1:], st.transforms, st.joints)


def _targets(ctx: BuildContext, op) -> List[int]:
    t = op.params.get("target", "main")
    n = len(ctx.meshes)
    if t == "main":
        return [0]
    if t == "last":
        return [n - 1]
    if t == "all":
        return list(range(n))
    if not 0 <= t < n:
        raise op.error(f"target {t} is out of range: the scene has objects 0..{n - 1}", "target")
    return [t]


def _move_joints(joints, R, T):
    """Carry the joint frames along with a similarity transform T whose rotation part is R."""
    out = joints.at[:, :3, :3].set(jnp.einsum("ij,kjl->kil", R, joints[:, :3, :3]))
    return out.at[:, :3, 3].set(joints[:, :3, 3] @ T[:3, :3].T + T[:3, 3])


def _rigid_step(ctx: BuildContext, op, make_T, rotation_part, log) -> Step:
    """A rigid/similarity op on its target objects: T = make_T(params, centre) composed on the
    left of each target's transform; the skeleton follows the main object."""
    ks = _targets(ctx, op)
    faces = {k: ctx.meshes[k].faces for k in ks}

    def apply(st: EditState, prm):
        p = prm[0]
        Ts, joints, info = list(st.transforms), st.joints, {}
        for k in ks:
            if "center" in p:
                c = p["center"]
            else:
                c = surface_centroid(apply_transform(st.vertices[k], Ts[k]), faces[k])
            T = make_T(p, c)
            Ts[k] = T @ Ts[k]
            info = {"T": T}
            if k == 0 and joints is not None:
                joints = _move_joints(joints, rotation_part(T), T)
        return EditState(st.vertices, tuple(Ts), joints), info

    return Step(apply, log)


def build_rotate(ctx: BuildContext, ops, ref: EditState) -> Step:
    op = ops[0]
    frame = op.params.get("frame", "world")
    cam = ctx.camera if frame == "camera" else None
    named = op.params.get("axis", "z")
    make_T = lambda p, c: rotation_transform(p.get("axis", named), p["degrees"], c, camera=cam,  # noqa: E731
                                             dtype=ctx.dtype)
    log = lambda info: f"rotate {op.params['degrees']} deg about {frame} axis {named}"  # noqa: E731
    return _rigid_step(ctx, op, make_T, lambda T: T[:3, :3], log)


def build_translate(ctx: BuildContext, ops, ref: EditState) -> Step:
    op = ops[0]
    camera_frame = op.params.get("frame", "world") == "camera"
    c2w = ctx.camera.world_to_camera[:3, :3].T.astype(ctx.dtype)

    def make_T(p, c):
        return translation_transform(c2w @ p["by"] if camera_frame else p["by"], dtype=ctx.dtype)

    eye = jnp.eye(3, dtype=ctx.dtype)
    log = lambda info: f"translate by {np.round(np.asarray(info['T'][:3, 3]), 6).tolist()} (world)"  # noqa: E731
    return _rigid_step(ctx, op, make_T, lambda T: eye, log)


def build_scale(ctx: BuildContext, ops, ref: EditState) -> Step:
    op = ops[0]
    f = op.params["factor"]
    if np.any(np.asarray(f, np.float64) <= 0):
        raise op.error(f"factor must be positive, got {f}", "factor")
    eye = jnp.eye(3, dtype=ctx.dtype)  # positive factors: the polar rotation of diag(f) is I
    make_T = lambda p, c: scale_transform(p["factor"], c, dtype=ctx.dtype)  # noqa: E731
    return _rigid_step(ctx, op, make_T, lambda T: eye, lambda info: f"scale by {f}")


RIGID_BUILDERS = {"rotate": build_rotate, "translate": build_translate, "scale": build_scale}
