"""Inverse sculpting: recover a hidden edit's numbers from its coarse render alone.

The hidden edit of the demo creature is a spec of three ops: a pose (the left shoulder raised),
an ARAP drag of the top of the head (feet fixed) and a turntable rotation. Its numbers, five of
them, are what ``deform.edit_params`` exposes as traced: the shoulder's angle about the viewing
axis, the drag's offset ``by`` (x, y, z) and the rotation's degrees. The target is the render of
``make_edit_fn(spec)(true numbers)`` from the reference camera (albedo, analytic silhouette
antialiasing); the fit starts near the identity edit (``START``) with the pose angle at each of
``POSE_STARTS``, runs each through the first, most blurred steps, and goes on with the lowest
loss. It runs Adam on

    L = mean((G_s x - G_s y)^2) + mean((x - y)^2) + w mean(mask(x) * D(y))

(x, y: RGB + mask of the fit and the target; G_s a Gaussian blur annealed from 6 px to none over
70 % of the steps; D the target silhouette's distance transform in image widths, which pulls
parts that left the target silhouette back in), through the edit program (LBS, the ARAP drag's
implicit adjoint, the rigid rotation) and the rasterizer. The loop is a jitted step in a Python
loop, so that renders along the way can be kept for the figure.

The creature is decimated (``--faces``, default 2000 of its 10212 triangles; vertex colours from
its texture) so that a step, whose ARAP adjoint runs tens of GMRES iterations each with a host
solve, takes about a second on a CPU instead of a minute.

    python experiments/inverse_sculpting.py [--steps 150] [--size 96] [--faces 2000]
        [--pose-starts=-45,-15,15,45] [--scout-steps 30] [--out DIR]

writes DIR/inverse_sculpting.png (loss curve; target, start and renders at a few iterations),
DIR/inverse_sculpting.md (recovered against true numbers) and DIR/inverse_sculpting.json.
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
from sculptjax.deform import build_edit_program, edit_params, parse_edit_spec
from sculptjax.demo import build_demo_asset, reference_camera
from sculptjax.raster import render, render_precompute

HIDDEN_EDIT = """
edits:
  - {op: pose, joint: left_shoulder, rotate_deg: [35, 0, 0]}
  - op: drag
    handles: {near: [0.0, 0.0, 0.586], radius: 0.06}
    by: [0.0, 0.12, -0.05]
    fixed: [{near: [0.05, 0.1, -0.57], radius: 0.08}, {near: [0.05, -0.1, -0.57], radius: 0.08}]
    max_iters: 10
  - {op: rotate, axis: z, degrees: 18, frame: world}
"""
# (name, op index, key, component or None, scale of one optimisation unit)
NUMBERS = (("pose left_shoulder rotate_deg[0] (deg)", 0, "rotate_deg", 0, 10.0),
           ("drag by[0] (x, toward the camera)", 1, "by", 0, 0.05),
           ("drag by[1] (y, sideways)", 1, "by", 1, 0.05),
           ("drag by[2] (z, up)", 1, "by", 2, 0.05),
           ("rotate degrees (about z)", 2, "degrees", None, 10.0))
START = (0.0, 0.0, 0.03, 0.0, 0.0)
"""The fit's start (the pose angle replaced by each of POSE_STARTS): no rotation, a small sideways
drag (the ARAP adjoint's GMRES stagnated from the rest shape itself, where the drag is the identity)."""
POSE_STARTS = (-45.0, -15.0, 15.0, 45.0)
"""Starting angles (deg) of the pose, 30° apart over the joint's range in view."""
SNAPSHOTS = (0, 10, 30, 75)


def _with_numbers(base, values):
    """``base`` (an edit_params pytree) with the five NUMBERS set to ``values`` (5,)."""
    ops = [dict(d) for d in base]
    for v, (_, i, key, comp, _) in zip(values, NUMBERS):
        ops[i][key] = v if comp is None else ops[i][key].at[comp].set(v)
    return tuple(ops)


def _numbers_of(params) -> np.ndarray:
    return np.array([float(params[i][key] if comp is None else params[i][key][comp])
                     for _, i, key, comp, _ in NUMBERS])


def decimated_creature(faces: int):
    """The demo creature with about ``faces`` triangles, coloured per vertex from its texture
    (the texel under the UV of the nearest original vertex), and its skeleton."""
    import fast_simplification
    from scipy.spatial import cKDTree

    from sculptjax.core import Mesh

    asset = build_demo_asset(texture_size=256, background_size=64)
    m = asset.mesh
    v, f = np.asarray(m.vertices, np.float64), np.asarray(m.faces)
    if faces < f.shape[0]:
        v2, f2 = fast_simplification.simplify(v.astype(np.float32), f.astype(np.int32),
                                              target_reduction=1.0 - faces / f.shape[0])
    else:
        v2, f2 = v, f
    uv_of_vertex = np.zeros((v.shape[0], 2), np.float32)
    uv_of_vertex[f.reshape(-1)] = np.asarray(m.uvs)[np.asarray(m.uv_faces).reshape(-1)]
    uv = uv_of_vertex[cKDTree(v).query(np.asarray(v2))[1]]
    tex = np.asarray(m.texture)[..., :3]
    h, w = tex.shape[:2]
    col = tex[np.clip(((1.0 - uv[:, 1]) * h).astype(int), 0, h - 1), np.mod((uv[:, 0] * w).astype(int), w)]
    return Mesh.create(v2, f2, vertex_colors=col), asset.skeleton


def make_problem(size: int, faces: int = 2000):
    """(image_of(values) -> (rgb, mask), true values (5,)).

    The edit runs in float64 (the ARAP drag's implicit adjoint, GMRES, stagnates in float32),
    the render in float32: this turns ``jax_enable_x64`` on for the process."""
    mesh, skeleton = decimated_creature(faces)
    cam = reference_camera(size)
    bg = jnp.full((size, size, 3), 0.5, jnp.float32)
    eye = jnp.eye(4, dtype=jnp.float32)
    jax.config.update("jax_enable_x64", True)  # after the float32 camera and scene arrays
    spec = parse_edit_spec(HIDDEN_EDIT, source="inverse_sculpting.HIDDEN_EDIT")
    program = build_edit_program(spec, mesh.replace(vertices=mesh.vertices.astype(jnp.float64)), skeleton=skeleton)
    truth = edit_params(spec, dtype=jnp.float64)
    zero = _with_numbers(truth, jnp.asarray(START, jnp.float64))

    def scene_of(params):
        m = program.mesh(params)
        m = m.replace(vertices=m.vertices.astype(jnp.float32))
        return Scene.create([SceneObject(m, eye, "creature")], cam, background=bg)

    pre = render_precompute(scene_of(truth), cam, headroom=1.5)
    pre = pre._replace(plan=pre.plan.merge(render_precompute(scene_of(zero), cam, headroom=1.5).plan))

    def image_of(values):
        r = render(scene_of(_with_numbers(truth, values)), cam, shading="albedo", precomputed=pre,
                   outputs=("rgb", "mask"))
        return r.rgb, r.mask

    return image_of, jnp.asarray(_numbers_of(truth), jnp.float64)


def _blur(x, sigma):
    n = x.shape[0]
    i = jnp.arange(n, dtype=jnp.float32)
    s = jnp.maximum(sigma, 0.25)
    g = jnp.exp(-0.5 * ((i[:, None] - i[None, :]) / s) ** 2) / (jnp.sqrt(2.0 * jnp.pi) * s)
    return jnp.einsum("ij,jkc,lk->ilc", g, x, g)


def fit(steps: int = 150, size: int = 96, lr: float = 0.08, outside_weight: float = 1.0, faces: int = 2000,
        pose_starts=POSE_STARTS, scout_steps: int = 30, verbose: bool = True):
    """Run the fit; returns a dict of the true, start and fitted numbers, the loss curve and snapshots.

    ``pose_starts``: starting angles (deg) of the pose; each runs ``scout_steps`` steps, the lowest
    loss goes on (its curve and snapshots are the ones returned)."""
    from scipy.ndimage import distance_transform_edt

    image_of, true = make_problem(size, faces)
    t_rgb, t_mask = image_of(true)
    target = jnp.concatenate([t_rgb, t_mask[..., None]], -1)
    dt = jnp.asarray(distance_transform_edt(np.asarray(t_mask) < 0.5) / size, jnp.float32)
    scale = jnp.asarray([s for *_, s in NUMBERS], jnp.float32)

    def loss_fn(u, sigma):
        rgb, mask = image_of(u * scale)
        x = jnp.concatenate([rgb, mask[..., None]], -1)
        loss = (jnp.mean((_blur(x, sigma) - _blur(target, sigma)) ** 2) + jnp.mean((x - target) ** 2)
                + outside_weight * jnp.mean(mask * dt))
        return loss, rgb

    opt = optax.adam(optax.cosine_decay_schedule(lr, steps, alpha=0.05))

    @jax.jit
    def step(u, state, sigma):
        (loss, rgb), g = jax.value_and_grad(loss_fn, has_aux=True)(u, sigma)
        with jax.numpy_dtype_promotion("standard"):  # optax mixes int32 counts and float decays
            upd, state = opt.update(g, state, u)
        return optax.apply_updates(u, upd), state, loss, rgb  # rgb: the render at u, before the update
    sigmas = np.concatenate([np.linspace(6.0, 0.0, max(1, int(0.7 * steps))), np.zeros(steps)])[:steps]
    t0 = time.perf_counter()

    def run(u, state, ks, snaps, losses, path, label):
        loss = None
        for k in ks:
            u_next, state, loss, rgb = step(u, state, jnp.float32(sigmas[k]))
            if k in SNAPSHOTS and snaps is not None:
                snaps[k] = np.asarray(rgb)
            u = u_next
            losses.append(float(loss))
            path.append(np.asarray(u * scale).tolist())
            if verbose and (k % 10 == 0 or k == ks[-1]):
                print(f"{label}step {k:4d}  loss {float(loss):.5f}  numbers {np.round(np.asarray(u * scale), 3)}  "
                      f"{time.perf_counter() - t0:.0f} s", flush=True)
        return u, state, float("nan") if loss is None else float(loss)

    # a few starts of the pose angle, each run through the first (most blurred) steps; the one with
    # the lowest loss there goes on: one view's silhouette has a local minimum per limb side
    scout = min(scout_steps, steps) if len(pose_starts) > 1 else 0
    runs = []
    for a in pose_starts:
        u0 = jnp.asarray(START, jnp.float32).at[0].set(a) / scale
        losses, path, snaps = [], [], {}
        u, state, loss = run(u0, opt.init(u0), range(scout), snaps, losses, path, f"start {a:+.0f}°  ")
        runs.append((loss, a, u, state, losses, path, snaps))
    scouted = [(a, loss) for loss, a, *_ in runs]
    _, start_angle, u, state, losses, path, snaps = min(runs, key=lambda r: r[0])
    u, state, _ = run(u, state, range(scout, steps), snaps, losses, path, "")
    snaps[steps] = np.asarray(step(u, state, jnp.float32(0.0))[3])  # the final render (its update unused)
    seconds = time.perf_counter() - t0
    start = np.asarray(START, np.float64).copy()
    start[0] = start_angle
    return {"true": np.asarray(true), "start": start, "scouted": scouted, "fitted": np.asarray(u * scale),
            "loss": losses, "path": path, "snapshots": snaps, "target": np.asarray(t_rgb), "seconds": seconds,
            "steps": steps, "size": size, "faces": faces}


def table(res: dict) -> str:
    """Markdown: every number, true / start / recovered / error."""
    lines = ["| number | true | start | recovered | error |", "|---|---:|---:|---:|---:|"]
    for (name, *_), t, s, f in zip(NUMBERS, res["true"], res["start"], res["fitted"]):
        lines.append(f"| {name} | {t:.3f} | {s:.3f} | {f:.3f} | {f - t:+.3f} |")
    return "\n".join(lines) + "\n"


def figure(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sorted(res["snapshots"])
    fig = plt.figure(figsize=(2.2 * (len(keys) + 1), 5.4))
    grid = fig.add_gridspec(2, len(keys) + 1, height_ratios=[1.0, 1.1])
    ax = fig.add_subplot(grid[0, :])
    ax.semilogy(res["loss"])
    ax.set_xlabel("Adam step")
    ax.set_ylabel("loss")
    ax.set_title("inverse sculpting: pose + ARAP drag + rotation from one coarse render")
    tiles = [("target", res["target"])] + [(f"step {k}", res["snapshots"][k]) for k in keys]
    for j, (title, img) in enumerate(tiles):
        a = fig.add_subplot(grid[1, j])
        a.imshow(np.clip(img, 0, 1))
        a.set_title(title, fontsize=9)
        a.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--size", type=int, default=96)
    p.add_argument("--lr", type=float, default=0.08)
    p.add_argument("--faces", type=int, default=2000, help="decimate the creature to about this many triangles")
    p.add_argument("--pose-starts", type=lambda t: tuple(float(x) for x in t.split(",")), default=POSE_STARTS,
                   help="starting angles of the pose, comma-separated (deg; write --pose-starts=-45,15 when the "
                        "first is negative)")
    p.add_argument("--scout-steps", type=int, default=30, help="steps each pose start runs before the best goes on")
    p.add_argument("--out", default="runs/inverse_sculpting")
    args = p.parse_args(argv)
    res = fit(args.steps, args.size, args.lr, faces=args.faces, pose_starts=args.pose_starts,
              scout_steps=args.scout_steps)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    figure(res, out / "inverse_sculpting.png")
    md = table(res) + "\nloss after the scouting steps, per pose start: " + ", ".join(
        f"{a:+.0f}° {loss:.5f}" for a, loss in res["scouted"]) + "\n"
    (out / "inverse_sculpting.md").write_text(md)
    (out / "inverse_sculpting.json").write_text(json.dumps(
        {"numbers": [n for n, *_ in NUMBERS], "true": res["true"].tolist(), "start": res["start"].tolist(),
         "scouted": res["scouted"], "fitted": res["fitted"].tolist(), "loss": res["loss"], "path": res["path"],
         "seconds": res["seconds"],
         "steps": res["steps"], "size": res["size"], "faces": res["faces"]}, indent=1))
    print("\n" + md + f"\n{args.steps} steps at {args.size}^2 in {res['seconds']:.1f} s; figure: "
          f"{out / 'inverse_sculpting.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
