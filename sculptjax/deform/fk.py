"""Forward kinematics over a ``core.Skeleton``.

Notation: J joints; ``rest_j`` (4x4) the world transform of joint j in the rest pose;
``Rot_j`` the local rotation of joint j (about its own origin, in its own rest frame). The posed
world transform of j is ``G_j = G_parent(j) · rest_parent⁻¹ · rest_j · Rot_j`` (root: an optional
translation ``T · rest_root · Rot_root``), and the skinning transform that moves rest-pose world
points is ``M_j = G_j · rest_j⁻¹`` (what ``lbs`` consumes).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.core.skeleton import Skeleton
from sculptjax.deform.rotations import axis_angle_to_matrix, euler_to_matrix, quaternion_to_matrix
from sculptjax.errors import InputError

__all__ = ["forward_kinematics", "local_rotation_matrices", "rigid_inverse"]

FORMATS = ("axis_angle", "quaternion", "euler_deg", "matrix")


def rigid_inverse(T: Float[Array, "... 4 4"]) -> Float[Array, "... 4 4"]:
    """Inverse of rigid (rotation + translation) 4x4 transforms."""
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = jnp.swapaxes(R, -1, -2)
    out = jnp.zeros_like(T).at[..., :3, :3].set(Rt)
    out = out.at[..., :3, 3].set(-jnp.einsum("...ij,...j->...i", Rt, t))
    return out.at[..., 3, 3].set(1.0)


def local_rotation_matrices(rotations, rotation_format: str = "axis_angle",
                            euler_order: str = "xyz") -> Float[Array, "J 3 3"]:
    """Convert per-joint rotations to (J, 3, 3) matrices.

    ``axis_angle``: (J, 3) radians; ``quaternion``: (J, 4) (w, x, y, z); ``euler_deg``: (J, 3)
    degrees, extrinsic in ``euler_order``; ``matrix``: (J, 3, 3).
    """
    r = jnp.asarray(rotations)
    if rotation_format == "axis_angle":
        if r.shape[-1] != 3:
            raise InputError(f"axis-angle rotations must be (J, 3), got {r.shape}")
        return axis_angle_to_matrix(r)
    if rotation_format == "quaternion":
        if r.shape[-1] != 4:
            raise InputError(f"quaternion rotations must be (J, 4) as (w, x, y, z), got {r.shape}")
        return quaternion_to_matrix(r)
    if rotation_format == "euler_deg":
        if r.shape[-1] != 3:
            raise InputError(f"Euler rotations must be (J, 3) degrees, got {r.shape}")
        return euler_to_matrix(r, euler_order)
    if rotation_format == "matrix":
        if r.shape[-2:] != (3, 3):
            raise InputError(f"rotation matrices must be (J, 3, 3), got {r.shape}")
        return r
    raise InputError(f"rotation_format must be one of {FORMATS}, got {rotation_format!r}")


@partial(jax.jit, static_argnames=("rotation_format", "euler_order"))  # eagerly: one program, not one per operation
def forward_kinematics(skeleton: Skeleton, local_rotations, *, rotation_format: str = "axis_angle",
                       euler_order: str = "xyz", root_translation=None):
    """Posed joint transforms.

    Args:
        skeleton: J joints (parents precede children).
        local_rotations: per-joint rotations in ``rotation_format`` (see ``local_rotation_matrices``).
        root_translation: optional (3,) world translation applied to the roots.
    Returns:
        (world (J, 4, 4) posed joint transforms G_j, skinning (J, 4, 4) transforms M_j = G_j rest_j⁻¹).
    Differentiable in the rotations; vmap over a leading pose axis for batches.
    """
    J = skeleton.num_joints
    Rloc = local_rotation_matrices(local_rotations, rotation_format, euler_order)
    if Rloc.shape[0] != J:
        raise InputError(f"got rotations for {Rloc.shape[0]} joints but the skeleton has {J}")
    rest = skeleton.rest_transforms.astype(Rloc.dtype)
    rest_inv = rigid_inverse(rest)
    rot4 = jnp.zeros((J, 4, 4), Rloc.dtype).at[:, :3, :3].set(Rloc).at[:, 3, 3].set(1.0)
    root_T = jnp.eye(4, dtype=Rloc.dtype)
    if root_translation is not None:
        root_T = root_T.at[:3, 3].set(jnp.asarray(root_translation, Rloc.dtype))
    G = []
    for j, p in enumerate(skeleton.parents):
        if p < 0:
            G.append(root_T @ rest[j] @ rot4[j])
        else:
            G.append(G[p] @ (rest_inv[p] @ rest[j]) @ rot4[j])
    G = jnp.stack(G)
    return G, G @ rest_inv
