"""``fit_camera``: the spherical camera that makes a mesh's silhouette match an object mask.

Notation: S starts, T steps, h x w the fitting resolution, H x W the mask's.
The camera is the one of docs/architecture.md, looking at the origin with +z up:
    position = d (cos e cos a, cos e sin a, sin e),  fy = fx = h / (2 tan(fovy / 2)),  (cx, cy).
The six numbers are optimised as u in R^6 about the start x0:
    e = e0 + 10 u0 (deg),  a = a0 + 10 u1 (deg),  d = d0 exp(0.1 u2),
    tan(fovy / 2) = tan(fovy0 / 2) exp(0.1 (u3 - u2)) (fovy0 when it is not fitted),
    cx = cx0 + 0.05 w u4,  cy = cy0 + 0.05 h u5,
so that one Adam learning rate moves each by a comparable image change. u2 alone is a dolly zoom
(the image scale f / d stays), u3 alone a zoom: the narrow valley of the silhouette loss along
f / d = const, where distance and field of view trade against each other, lies along an axis. The silhouette s is the
rendered white-on-black albedo image with analytic antialiasing (``render``; nvdiffrast's
silhouette gradients, Laine et al. 2020), compared to the mask m by
    L(u, sigma) = mean((G_sigma s - G_sigma m)^2) + mean((s - m)^2),
G_sigma a Gaussian blur whose sigma anneals from ``blur`` pixels to none over the first 60 % of
the steps (coarse to fine: a wide blur gives a gradient where the silhouettes do not overlap).
Each start (elevation / azimuth offsets around ``init``) runs T Adam steps in one ``lax.scan``;
the starts run in one ``lax.map``, and the start with the lowest final plain MSE wins.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple, Optional, Sequence, Tuple, Union

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float

from sculptjax.core.camera import Camera, look_at, spherical_position
from sculptjax.core.mesh import Mesh
from sculptjax.core.scene import Scene
from sculptjax.errors import InputError
from sculptjax.raster.antialias import antialias_topology
from sculptjax.raster.binning import RasterPlan
from sculptjax.raster.render import RenderPrecompute, render, render_precompute

__all__ = ["CameraParams", "CameraFit", "camera_params", "params_camera", "fit_camera", "silhouette",
           "FIT_FIELDS", "DEFAULT_OFFSETS"]

FIT_FIELDS = ("elevation", "azimuth", "distance", "fovy", "principal")
"""The camera numbers ``fit_camera`` can fit (``principal`` is the pair cx, cy)."""

DEFAULT_OFFSETS = ((0.0, 0.0), (0.0, -20.0), (0.0, 20.0), (-10.0, 0.0), (10.0, 0.0))
"""(elevation, azimuth) offsets in degrees of the default starts around ``init``."""

_SCALE = np.array([10.0, 10.0, 0.1, 0.1, 0.05, 0.05], np.float32)
_ANNEAL = 0.6


class CameraParams(NamedTuple):
    """A look-at-origin camera as numbers: elevation, azimuth, fovy (degrees), distance (world
    units), principal point cx, cy (pixels of the camera's image). Each a float32 scalar."""

    elevation: Float[Array, ""]
    azimuth: Float[Array, ""]
    distance: Float[Array, ""]
    fovy: Float[Array, ""]
    cx: Float[Array, ""]
    cy: Float[Array, ""]


class CameraFit(NamedTuple):
    """The result of ``fit_camera``.

    Fields: camera (the best fit, at the mask's size), params (its CameraParams, principal point
    in the mask's pixels), loss (its final plain silhouette MSE at the fitting size), start_losses
    (S,) every start's final MSE, history (S, T) every start's loss per step, best (index of the
    winning start), starts (S, 2) the (elevation, azimuth) each start began at, plan the raster
    plan the fit ran with (pass it to further fits to reuse the compiled fit).
    """

    camera: Camera
    params: CameraParams
    loss: Float[Array, ""]
    start_losses: Float[Array, "S"]
    history: Float[Array, "S T"]
    best: int
    starts: Float[Array, "S 2"]
    plan: RasterPlan


def camera_params(camera: Camera) -> CameraParams:
    """The spherical numbers of a camera that looks at the origin with +z up (its position and
    intrinsics; a camera aimed elsewhere is described by where it sits, not where it looks)."""
    p = camera.position
    d = jnp.linalg.norm(p)
    e = jnp.rad2deg(jnp.arcsin(jnp.clip(p[2] / d, -1.0, 1.0)))
    a = jnp.rad2deg(jnp.arctan2(p[1], p[0]))
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return CameraParams(f32(e), f32(a), f32(d), f32(camera.fovy), f32(camera.cx), f32(camera.cy))


def params_camera(p: CameraParams, *, width: int, height: int, near=0.1, far=100.0) -> Camera:
    """The Camera of spherical numbers ``p`` (traced numbers allowed: usable under jit / grad)."""
    eye = spherical_position(p.elevation, p.azimuth, p.distance)
    return Camera.create(look_at(eye), width=width, height=height, fovy=jnp.asarray(p.fovy, jnp.float32),
                         cx=p.cx, cy=p.cy, near=jnp.asarray(near, jnp.float32),
                         far=jnp.asarray(far, jnp.float32))


def silhouette(scene: Scene, camera: Camera, precomputed: RenderPrecompute) -> Float[Array, "H W"]:
    """The antialiased coverage of a white silhouette scene (``_silhouette_scene``) in [0, 1]."""
    return render(scene, camera, shading="albedo", precomputed=precomputed, outputs=("rgb",)).rgb[..., 0]


def _silhouette_scene(mesh: Mesh, camera: Camera) -> Scene:
    white = Mesh(mesh.vertices, mesh.faces, vertex_colors=jnp.ones((mesh.vertices.shape[0], 3), jnp.float32))
    return Scene.create([white], camera, background=jnp.zeros((camera.height, camera.width, 3), jnp.float32))


def _gauss_matrix(n: int, sigma) -> Float[Array, "n n"]:
    """(n, n) Gaussian blur along one axis, zero padded, rows normalised over the full kernel."""
    i = jnp.arange(n, dtype=jnp.float32)
    s = jnp.maximum(sigma, 0.25)
    k = jnp.exp(-0.5 * ((i[:, None] - i[None, :]) / s) ** 2)
    return k / (jnp.sqrt(2.0 * jnp.pi) * s)


def _loss(sil, target, sigma):
    gh, gw = _gauss_matrix(sil.shape[0], sigma), _gauss_matrix(sil.shape[1], sigma)
    blur = lambda x: gh @ x @ gw.T
    return jnp.mean((blur(sil) - blur(target)) ** 2) + jnp.mean((sil - target) ** 2)


def _unpack(u, x0, h: int, w: int, free) -> CameraParams:
    """CameraParams from the optimisation vector u about the start x0 (see the module notes);
    free (6,) is 1 where a number is fitted (a kept field of view is not dolly-zoomed)."""
    fov = 2.0 * jnp.rad2deg(jnp.arctan(jnp.tan(jnp.deg2rad(x0[3]) / 2.0)
                                       * jnp.exp(_SCALE[3] * u[3] - _SCALE[2] * u[2] * free[3])))
    return CameraParams(x0[0] + _SCALE[0] * u[0], x0[1] + _SCALE[1] * u[1], x0[2] * jnp.exp(_SCALE[2] * u[2]),
                        fov, x0[4] + _SCALE[4] * w * u[4], x0[5] + _SCALE[5] * h * u[5])


@partial(jax.jit, static_argnames=("steps", "plan"))
def _fit_starts(scene: Scene, faces, topology, target, x0s, free, lr, blur, blur_min, near, far, *, steps: int,
                plan):
    """T Adam steps from each start x0s[s] (S, 6); returns (final u (S, 6), final MSE (S,), history (S, T))."""
    h, w = target.shape
    pre = RenderPrecompute(faces, topology, plan)

    def loss_of(u, x0, sigma):
        cam = params_camera(_unpack(u * free, x0, h, w, free), width=w, height=h, near=near, far=far)
        return _loss(silhouette(scene, cam, pre), target, sigma)

    opt = optax.adam(optax.cosine_decay_schedule(lr, steps, alpha=0.02))
    anneal = max(1, int(_ANNEAL * steps))

    def one_start(x0):
        def step(carry, k):
            u, state = carry
            sigma = jnp.maximum(blur * (1.0 - k.astype(jnp.float32) / anneal), blur_min)
            loss, g = jax.value_and_grad(loss_of)(u, x0, sigma)
            with jax.numpy_dtype_promotion("standard"):  # optax mixes int32 counts and float decays
                upd, state = opt.update(g * free, state, u)
            return (optax.apply_updates(u, upd), state), loss

        u0 = jnp.zeros(6, jnp.float32)
        (u, _), hist = jax.lax.scan(step, (u0, opt.init(u0)), jnp.arange(steps))
        return u, loss_of(u, x0, jnp.float32(0.0)), hist

    return jax.lax.map(one_start, x0s)


def _target_at(mask, size: int) -> Tuple[Float[Array, "h w"], Tuple[float, float]]:
    m = np.asarray(mask, np.float32)
    if m.ndim != 2 or min(m.shape) < 8:
        raise InputError(f"fit_camera: mask must be an (H, W) image of at least 8x8 pixels, got {m.shape}")
    if not np.isfinite(m).all() or m.min() < 0 or m.max() > 1:
        raise InputError("fit_camera: mask must hold finite values in [0, 1] (1 on the object)")
    if (m > 0.5).sum() < 4:
        raise InputError("fit_camera: the mask is (almost) empty: there is no silhouette to fit")
    H, W = m.shape
    s = min(1.0, size / max(H, W))
    h, w = max(8, round(H * s)), max(8, round(W * s))
    t = jnp.asarray(m) if (h, w) == (H, W) else jax.image.resize(jnp.asarray(m), (h, w), "linear", antialias=True)
    return t, (w / W, h / H)


def _fit_mask(fit: Sequence[str]) -> np.ndarray:
    if isinstance(fit, str) or not set(fit) <= set(FIT_FIELDS) or not fit:
        raise InputError(f"fit_camera: fit must be a non-empty subset of {FIT_FIELDS}, got {fit!r}")
    on = {"elevation": (0,), "azimuth": (1,), "distance": (2,), "fovy": (3,), "principal": (4, 5)}
    free = np.zeros(6, np.float32)
    for name in fit:
        free[list(on[name])] = 1.0
    return free


def fit_camera(mesh: Mesh, mask: Float[Array, "H W"], init: Union[Camera, CameraParams], *,
               steps: int = 150, lr: float = 0.05, blur: float = 4.0, blur_min: float = 1.0,
               offsets: Sequence[Tuple[float, float]] = DEFAULT_OFFSETS,
               fit: Sequence[str] = FIT_FIELDS, size: int = 128,
               plan: Optional[RasterPlan] = None) -> CameraFit:
    """Fit elevation, azimuth, distance, fovy and principal point so the mesh's silhouette is ``mask``.

    Args:
        mesh: the object (its vertices in world units; textures are ignored).
        mask: (H, W) object mask in [0, 1] (soft masks allowed).
        init: a Camera (of the mask's size, looking at the origin) or CameraParams in the mask's
            pixels; the numbers not in ``fit`` stay at its values.
        steps, lr, blur: Adam steps per start, its peak learning rate (cosine decay), the starting
            blur in pixels of the fitting size (module notes).
        offsets: (elevation, azimuth) offsets in degrees of the starts around ``init``.
        fit: which of FIT_FIELDS to fit.
        size: the longer side, in pixels, of the resolution the fit renders at (the mask is
            resized to it; the returned camera is at the mask's size).
        plan: the rasterizer's capacities (``RasterPlan``); None measures them over the starts'
            cameras. The fit compiles once per plan (and shapes, step count): fits of one mesh at
            one size that pass the same plan, e.g. an earlier fit's ``CameraFit.plan``, share one
            compiled program. Views the plan does not cover spill (slower, never wrong).
    Returns:
        CameraFit (the best start's camera and numbers, the losses of all starts).
    """
    if int(steps) < 1:
        raise InputError(f"fit_camera: steps must be >= 1, got {steps}")
    off = np.asarray(offsets, np.float32)
    if off.ndim != 2 or off.shape[1] != 2 or off.shape[0] < 1 or not np.isfinite(off).all():
        raise InputError(f"fit_camera: offsets must be a non-empty list of (elevation, azimuth) pairs, got {offsets!r}")
    for name, v in (("lr", lr), ("blur", blur), ("blur_min", blur_min)):
        if not np.isfinite(v) or v < 0 or (name == "lr" and v == 0):
            raise InputError(f"fit_camera: {name} must be a finite number > 0, got {v}")
    if plan is not None and not isinstance(plan, RasterPlan):
        raise InputError(f"fit_camera: plan must be a RasterPlan or None, got {type(plan).__name__}")
    free = _fit_mask(fit)
    target, scale = _target_at(mask, int(size))
    H, W = np.asarray(mask).shape
    h, w = target.shape
    if isinstance(init, Camera):
        if (init.width, init.height) != (W, H):
            raise InputError(f"fit_camera: init renders {init.width}x{init.height} but the mask is {W}x{H}")
        near, far = init.near, init.far
        init = camera_params(init)
    elif isinstance(init, CameraParams):
        near, far = jnp.float32(0.1), jnp.float32(100.0)
    else:
        raise InputError(f"fit_camera: init must be a Camera or CameraParams, got {type(init).__name__}")
    x = np.array([float(v) for v in init], np.float32)
    if not np.isfinite(x).all() or x[2] <= 0 or not 0 < x[3] < 180:
        raise InputError(f"fit_camera: init {init} needs finite numbers, distance > 0 and fovy in (0, 180)")
    x[4:] *= np.asarray(scale, np.float32)
    x0s = np.repeat(x[None], off.shape[0], 0)
    x0s[:, :2] += off
    cam0 = params_camera(CameraParams(*map(jnp.float32, x)), width=w, height=h, near=near, far=far)
    scene = _silhouette_scene(mesh, cam0)
    starts = jax.vmap(lambda r: params_camera(_unpack(jnp.zeros(6, jnp.float32), r, h, w, free), width=w, height=h,
                                              near=near, far=far))(jnp.asarray(x0s))
    if plan is None:
        pre = render_precompute(scene, starts, headroom=1.5)
    else:
        faces = jnp.asarray(mesh.faces, jnp.int32)  # the scene's one object: nothing to measure
        pre = RenderPrecompute(faces, antialias_topology(faces), plan)
    u, final, hist = _fit_starts(scene, pre.faces, pre.topology, target, jnp.asarray(x0s), jnp.asarray(free),
                                 jnp.float32(lr), jnp.float32(blur), jnp.float32(blur_min), near, far,
                                 steps=int(steps), plan=pre.plan)
    best = int(np.argmin(np.asarray(final)))
    p = _unpack(u[best] * free, jnp.asarray(x0s[best]), h, w, free)
    p = p._replace(cx=p.cx / scale[0], cy=p.cy / scale[1])
    cam = params_camera(p, width=W, height=H, near=near, far=far)
    return CameraFit(cam, p, final[best], final, hist, best, jnp.asarray(x0s[:, :2]), pre.plan)
