"""Dual-quaternion skinning (Kavan et al. 2007): blend unit dual quaternions, normalise, apply.

A rigid transform (R, t) is the dual quaternion q_r + ε q_d with q_r the rotation quaternion
(w, x, y, z) and q_d = ½ (0, t) ⊗ q_r. Blending flips each joint's quaternion into the hemisphere
of the vertex's most-weighted joint (the usual antipodality fix), so skinning keeps volume at
twisted joints where LBS collapses ("candy wrapper").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from sculptjax.deform.rotations import matrix_to_quaternion

__all__ = ["dual_quaternion_skinning", "transforms_to_dual_quaternions"]


def _qmul(a, b):
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack([aw * bw - ax * bx - ay * by - az * bz,
                      aw * bx + ax * bw + ay * bz - az * by,
                      aw * by - ax * bz + ay * bw + az * bx,
                      aw * bz + ax * by - ay * bx + az * bw], -1)


def transforms_to_dual_quaternions(T: Float[Array, "J 4 4"]):
    """Rigid 4x4 transforms to (real (J, 4), dual (J, 4)) quaternion parts."""
    qr = matrix_to_quaternion(T[:, :3, :3])
    t = jnp.concatenate([jnp.zeros_like(T[:, :1, 3]), T[:, :3, 3]], -1)
    return qr, 0.5 * _qmul(t, qr)


@jax.jit  # one program when called eagerly, not one per array operation
def dual_quaternion_skinning(vertices: Float[Array, "V 3"], weights: Float[Array, "V J"],
                             joint_transforms: Float[Array, "J 4 4"]) -> Float[Array, "V 3"]:
    """Skin with rigid joint transforms (J, 4, 4) by blended dual quaternions; returns (V, 3)."""
    qr, qd = transforms_to_dual_quaternions(joint_transforms)
    w = weights.astype(qr.dtype)
    pivot = qr[jnp.argmax(w, axis=1)]  # V 4
    sign = jnp.where(jnp.einsum("vk,jk->vj", pivot, qr) < 0, -1.0, 1.0).astype(qr.dtype)
    ws = w * sign
    br = ws @ qr
    bd = ws @ qd
    n = jnp.linalg.norm(br, axis=-1, keepdims=True)
    br, bd = br / n, bd / n
    # rotation of v by br, then translation t = 2 (bd ⊗ conj(br)).xyz
    conj = br * jnp.array([1.0, -1.0, -1.0, -1.0], br.dtype)
    vq = jnp.concatenate([jnp.zeros_like(vertices[:, :1]), vertices.astype(br.dtype)], -1)
    rotated = _qmul(_qmul(br, vq), conj)[:, 1:]
    t = 2.0 * _qmul(bd, conj)[:, 1:]
    return rotated + t
