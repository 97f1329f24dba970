"""Recover joint angles of the demo creature from a target image by gradient descent.

The gradient-based extension no other Image Sculpting implementation offers: the posed mesh is
``lbs(forward_kinematics(skeleton, angles))`` with bone-heat skinning weights, rendered by the
differentiable rasterizer (textured albedo over a flat background, analytic silhouette
antialiasing so that silhouette edges carry gradients to the vertices), and compared to a
target render in another pose with a colour + silhouette loss. Adam on the joint angles.

Each fitted joint is a hinge about the world x axis (the reference camera's viewing axis), the
axis a single front view observes. Every start is 30 degrees off its target, each limb turned away
from the body. Measured limits of a single view (kept out of the default problem, reported in
docs/experiments.md): a start that folds a limb over the torso can settle with the limb hidden in
the body's silhouette, and an in-plane tilt of the near-spherical head changes the silhouette so
little that a 30-degree error is outside the loss's basin.

    python experiments/fit_pose_by_gradient.py [--steps 150] [--size 128] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from sculptjax.core import Scene, SceneObject
from sculptjax.deform import bone_heat_weights, forward_kinematics, lbs
from sculptjax.demo import build_demo_asset, reference_camera
from sculptjax.raster import render, render_precompute

JOINTS = ("left_shoulder", "left_elbow", "right_shoulder", "right_elbow", "left_hip", "right_hip")
TARGET_DEG = (25.0, -20.0, -30.0, 15.0, 12.0, -10.0)
# +x rotations raise the left limbs (+y side) and lower the right ones: each start is 30 degrees off
# its target, turned away from the body.
START_OFFSET_DEG = (30.0, 30.0, -30.0, -30.0, 30.0, -30.0)
INITIAL_ERROR_DEG = 30.0


def make_problem(size: int = 128, seed: int = 0):
    """Asset, weights, camera, the fixed render precompute and a pose -> image function."""
    asset = build_demo_asset(texture_size=256, background_size=size)
    sk = asset.skeleton
    mesh = asset.mesh
    weights = jnp.asarray(bone_heat_weights(mesh.vertices, mesh.faces, sk), jnp.float32)
    cam = reference_camera(size)
    bg = jnp.full((size, size, 3), 0.5, jnp.float32)
    scene = Scene.create([SceneObject(mesh, jnp.eye(4, dtype=jnp.float32), "creature")], cam, background=bg)
    pre = render_precompute(scene, cam)
    idx = jnp.asarray([sk.index(j) for j in JOINTS])
    axis = jnp.array([1.0, 0.0, 0.0], jnp.float32)

    def image_of(angles_deg):
        aa = jnp.zeros((sk.num_joints, 3), jnp.float32)
        aa = aa.at[idx].set(jnp.deg2rad(angles_deg)[:, None] * axis)
        _, M = forward_kinematics(sk, aa)
        posed = lbs(mesh.vertices, weights, M)
        s = scene.replace(objects=(scene.objects[0].replace(mesh=mesh.replace(vertices=posed)),))
        r = render(s, cam, shading="albedo", precomputed=pre)
        return r.rgb, r.mask

    return image_of


def gaussian_blur(x, sigma, radius: int = 16):
    """Separable Gaussian blur of an (H, W, C) image with a traced sigma (pixels), zero padded."""
    r = jnp.arange(-radius, radius + 1, dtype=x.dtype)
    k = jnp.exp(-0.5 * (r / sigma) ** 2)
    k = k / k.sum()
    conv = lambda a, axis: jnp.apply_along_axis(lambda v: jnp.convolve(v, k, mode="same"), axis, a)
    return conv(conv(x, 0), 1)


def blurred_mse(x, y, sigma):
    """MSE between Gaussian-blurred images: a wide blur early widens the loss's basin (coarse to
    fine), sigma -> 0 recovers the plain colour + silhouette MSE whose minimum is the target."""
    return jnp.mean((gaussian_blur(x, sigma) - gaussian_blur(y, sigma)) ** 2) + jnp.mean((x - y) ** 2)


def fit_pose(steps: int = 150, size: int = 128, lr: float = 2.0, seed: int = 0, verbose: bool = True,
             silhouette_weight: float = 1.0):
    """Fit the hinge angles; returns (target, initial, fitted) angles in degrees and the loss curve."""
    image_of = make_problem(size, seed)
    target = jnp.asarray(TARGET_DEG, jnp.float32)
    init = target + jnp.asarray(START_OFFSET_DEG, jnp.float32)
    t_rgb, t_mask = image_of(target)

    t_img = jnp.concatenate([t_rgb, t_mask[..., None]], -1)
    # Distance (in image widths) to the target silhouette: a part outside it is pulled back in from
    # any distance, which the colour term alone cannot do once parts no longer overlap.
    from scipy.ndimage import distance_transform_edt

    dt = jnp.asarray(distance_transform_edt(np.asarray(t_mask) < 0.5) / size, jnp.float32)

    def loss_fn(a, sigma):
        rgb, mask = image_of(a)
        outside = jnp.mean(mask * dt)
        return blurred_mse(jnp.concatenate([rgb, mask[..., None]], -1), t_img, sigma) + silhouette_weight * outside

    opt = optax.adam(optax.cosine_decay_schedule(lr, steps, alpha=0.05))
    step = jax.jit(lambda a, s, sigma: _adam_step(loss_fn, opt, a, s, sigma))
    # sigma anneals geometrically from 8 px to 0.5 px over the first 70 % of the steps.
    sigmas = np.geomspace(8.0, 0.5, max(1, int(0.7 * steps)))
    a, state = init, opt.init(init)
    losses = []
    t0 = time.perf_counter()
    for k in range(steps):
        sigma = float(sigmas[min(k, len(sigmas) - 1)])
        a, state, loss = step(a, state, jnp.float32(sigma))
        losses.append(float(loss))
        if verbose and (k % 25 == 0 or k == steps - 1):
            err = np.abs(np.asarray(a - target))
            print(f"step {k:4d}  loss {float(loss):.6f}  max angle error {err.max():6.2f} deg", flush=True)
    if verbose:
        print(f"{steps} steps in {time.perf_counter() - t0:.1f} s")
    return np.asarray(target), np.asarray(init), np.asarray(a), losses


def _adam_step(loss_fn, opt, a, state, sigma):
    loss, g = jax.value_and_grad(loss_fn)(a, sigma)
    upd, state = opt.update(g, state, a)
    return optax.apply_updates(a, upd), state, loss


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--lr", type=float, default=2.0)
    p.add_argument("--out", default=None, help="write fit_pose.json here")
    args = p.parse_args(argv)
    target, init, fitted, losses = fit_pose(args.steps, args.size, args.lr)
    err = np.abs(fitted - target)
    print(f"\n{'joint':16s} {'target':>8s} {'start':>8s} {'fitted':>8s} {'error':>7s}")
    for j, t, i, f, e in zip(JOINTS, target, init, fitted, err):
        print(f"{j:16s} {t:8.2f} {i:8.2f} {f:8.2f} {e:7.2f}")
    ok = bool(np.all(err < 2.0))
    print(f"\nmax error {err.max():.2f} deg (goal < 2 deg from {INITIAL_ERROR_DEG:.0f} deg): {'reached' if ok else 'NOT reached'}")
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / "fit_pose.json").write_text(json.dumps(
            {"joints": list(JOINTS), "target": target.tolist(), "initial": init.tolist(),
             "fitted": fitted.tolist(), "error_deg": err.tolist(), "loss": losses}, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
