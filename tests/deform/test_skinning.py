"""FK, LBS, dual quaternions and bone-heat weights."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from sculptjax.core import Skeleton
from sculptjax.deform import (bone_heat_weights, dual_quaternion_skinning, forward_kinematics, lbs,
                              rotation_about_axis)
from sculptjax.deform.rotations import euler_to_matrix, matrix_to_quaternion, quaternion_to_matrix

# One compiled program per function and input shape: called eagerly, FK's joint loop and the
# skinning run op by op, one tiny program per primitive.
_fk = jax.jit(forward_kinematics, static_argnames=("rotation_format", "euler_order"))
_lbs = jax.jit(lbs)
_dqs = jax.jit(dual_quaternion_skinning)
_rotations = jax.jit(lambda eul: (euler_to_matrix(eul), matrix_to_quaternion(euler_to_matrix(eul)),
                                  quaternion_to_matrix(matrix_to_quaternion(euler_to_matrix(eul)))))


def _arm():
    """A closed tube along +x from -0.3 to 3.3 (radius 0.3), joints at x = 0, 1.5 (elbow), 3 (wrist)."""
    cap = trimesh.creation.cylinder(radius=0.3, segment=[[-0.3, 0, 0], [3.3, 0, 0]], sections=16)
    v, f = trimesh.remesh.subdivide_to_size(cap.vertices, cap.faces, max_edge=0.15)
    cap = trimesh.Trimesh(v, f)
    sk = Skeleton.create(["shoulder", "elbow", "wrist"], [-1, 0, 1],
                         positions=[[0, 0, 0], [1.5, 0, 0], [3.0, 0, 0]])
    return cap, sk


def test_fk_hand_computed_chain():
    _, sk = _arm()
    rot = np.zeros((3, 3), np.float32)
    rot[:2, 2] = np.pi / 2
    G, M = _fk(sk, rot)
    # shoulder turns +90 about z: elbow at (0, 1.5, 0); elbow turns another 90: wrist at (-1.5, 1.5, 0)
    np.testing.assert_allclose(np.asarray(G[:, :3, 3]), [[0, 0, 0], [0, 1.5, 0], [-1.5, 1.5, 0]], atol=1e-6)
    np.testing.assert_allclose(np.asarray(G[2, :3, :3]), np.diag([-1.0, -1.0, 1.0]), atol=1e-6)
    # skinning transform of the wrist maps its rest position onto its posed one
    np.testing.assert_allclose((np.asarray(M[2]) @ [3.0, 0, 0, 1])[:3], [-1.5, 1.5, 0], atol=1e-6)
    # the formats agree: Euler degrees, quaternions, matrices
    eul = np.array([[0, 0, 90.0], [0, 0, 90.0], [0, 0, 0]], np.float32)
    Ge, _ = _fk(sk, eul, rotation_format="euler_deg")
    R, q, Rq = _rotations(eul)
    Gq, _ = _fk(sk, q, rotation_format="quaternion")
    np.testing.assert_allclose(np.asarray(Ge), np.asarray(G), atol=1e-6)
    np.testing.assert_allclose(np.asarray(Gq), np.asarray(G), atol=1e-6)
    np.testing.assert_allclose(np.asarray(Rq), np.asarray(R), atol=1e-6)


def test_identity_lbs_is_exact_and_rigid_equals_mesh_transform(rng):
    cap, sk = _arm()
    V = np.asarray(cap.vertices, np.float32)
    W = rng.dirichlet(np.ones(3), len(V)).astype(np.float32)
    _, M = _fk(sk, np.zeros((3, 3), np.float32))
    assert np.array_equal(np.asarray(_lbs(V, W, M)), V)
    np.testing.assert_allclose(np.asarray(_dqs(V, W, M)), V, atol=1e-6)
    # rotating the root and translating it moves the whole mesh rigidly, for LBS and DQS alike
    R = np.asarray(jax.jit(rotation_about_axis)(np.array([1.0, 2.0, 0.5], np.float32), 37.0))
    rot = np.stack([R, np.eye(3, dtype=np.float32), np.eye(3, dtype=np.float32)])
    t = np.array([0.3, -0.2, 1.0], np.float32)
    _, M = _fk(sk, rot, rotation_format="matrix", root_translation=t)
    expect = V @ R.T + t
    np.testing.assert_allclose(np.asarray(_lbs(V, W, M)), expect, atol=1e-5)
    np.testing.assert_allclose(np.asarray(_dqs(V, W, M)), expect, atol=1e-5)


def test_lbs_is_differentiable_and_batched():
    cap, sk = _arm()
    V = np.asarray(cap.vertices, np.float32)
    W = np.asarray(bone_heat_weights(cap.vertices, cap.faces, sk), np.float32)

    @jax.jit
    def tip_height(angle):
        rot = jnp.zeros((3, 3)).at[1, 2].set(angle)
        return lbs(V, W, forward_kinematics(sk, rot)[1])[:, 1].max()

    g = jax.jit(jax.grad(tip_height))(0.3)
    fd = (tip_height(0.3 + 1e-2) - tip_height(0.3 - 1e-2)) / 2e-2
    assert abs(float(g) - float(fd)) < 2e-2 * abs(float(fd))
    angles = jnp.linspace(0, 1, 4)
    batched = jax.jit(jax.vmap(lambda a: lbs(V, W, forward_kinematics(sk, jnp.zeros((3, 3)).at[1, 2].set(a))[1])))(angles)
    assert batched.shape == (4,) + V.shape
    np.testing.assert_allclose(np.asarray(batched[0]), np.asarray(V), atol=1e-6)


def test_bone_heat_weights_partition_nonneg_local():
    cap, sk = _arm()
    W = bone_heat_weights(cap.vertices, cap.faces, sk)
    assert W.shape == (len(cap.vertices), 3)
    assert W.min() >= 0.0
    np.testing.assert_allclose(W.sum(1), 1.0, atol=1e-5)
    x = cap.vertices[:, 0]
    # locality: the upper arm belongs to the shoulder, the forearm to the elbow, the hand to the wrist
    assert W[x < 0.8, 0].min() > 0.95
    assert W[(x > 2.0) & (x < 2.6), 1].min() > 0.85
    assert W[x > 3.25, 2].min() > 0.75
    assert W[x < 0.8, 2].max() == 0.0  # far away: exactly zero
    assert W[x > 3.25, 0].max() == 0.0
    # the elbow region blends
    mid = (x > 1.4) & (x < 1.6)
    assert mid.sum() > 0 and np.all((W[mid, 0] > 0.3) & (W[mid, 1] > 0.3))


def test_bone_heat_pose_bends_forearm_only():
    cap, sk = _arm()
    W = np.asarray(bone_heat_weights(cap.vertices, cap.faces, sk), np.float32)
    rot = np.zeros((3, 3), np.float32)
    rot[1, 2] = np.pi / 2
    Vp = np.asarray(_lbs(np.asarray(cap.vertices, np.float32), W, _fk(sk, rot)[1]))
    x = cap.vertices[:, 0]
    assert np.abs(Vp[x < 0.5] - cap.vertices[x < 0.5]).max() < 0.03
    tip = np.argmin(np.linalg.norm(cap.vertices - [3.3, 0, 0], axis=1))
    np.testing.assert_allclose(Vp[tip], [1.5, 1.5 + 0.3, 0.0], atol=1e-2)


def test_bone_heat_agrees_with_libigl_bbw_reference():
    from sculptjax.deform import bbw_weights_igl

    cap, sk = _arm()
    Wb = bbw_weights_igl(cap.vertices, cap.faces, sk)
    Wh = bone_heat_weights(cap.vertices, cap.faces, sk)
    assert Wb.min() >= 0.0
    np.testing.assert_allclose(Wb.sum(1), 1.0, atol=1e-5)
    # the two methods give every vertex mostly to the same joint
    assert (Wb.argmax(1) == Wh.argmax(1)).mean() > 0.9
    x = cap.vertices[:, 0]
    assert Wb[x < 0.8, 0].min() > 0.9
