"""Linear blend skinning (Magnenat-Thalmann et al. 1988): ``v'_i = Σ_j w_ij M_j v_i``.

Notation: V vertices, J joints, weights W (V, J) rows summing to one, M_j (4x4) skinning
transforms from ``forward_kinematics`` (rest-pose world → posed world).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["lbs"]


@jax.jit  # one program when called eagerly (building an edit), not one per array operation
def lbs(vertices: Float[Array, "V 3"], weights: Float[Array, "V J"],
        joint_transforms: Float[Array, "J 4 4"]) -> Float[Array, "V 3"]:
    """Skin rest-pose vertices with per-joint affine transforms; differentiable, vmap over poses.

    Written as ``v + Σ_j w_ij (M_j - I) v`` so that identity transforms return the input bit for
    bit even when the weights' rows sum to one only up to rounding.
    """
    D = joint_transforms[:, :3, :] - jnp.eye(4, dtype=joint_transforms.dtype)[:3]
    A = jnp.einsum("vj,jab->vab", weights.astype(D.dtype), D)
    v = vertices.astype(A.dtype)
    return v + (jnp.einsum("vab,vb->va", A[:, :, :3], v) + A[:, :, 3])
