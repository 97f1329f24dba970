"""Image preprocessing for the metric networks, equal to transformers' image processors.

``ViTImageProcessor``, ``CLIPImageProcessor`` and ``DPTImageProcessor`` resize with PIL (their
numpy/PIL backend): a separable, antialiased resampling whose filter support widens by the
downscale factor (PIL ``ImagingResample``; bicubic a = -0.5, bilinear = triangle), then centre
crop, rescale to [0, 1], normalise ``(x - mean) / std``. Here the same resampling is a pair of
precomputed (out, in) matrices applied in float32 under jit (so it is differentiable), clamped to
[0, 1] after each pass as PIL's uint8 store does. The installed Pillow resamples a shrinking axis
before a growing one, else horizontally first; we follow that order, because the clamp between
passes makes the order matter (by up to ~20/255 on white noise). The resized image is rounded to
1/255 as the reference's uint8 result is (a straight-through rounding: gradients pass as if it
were not there). Measured against the reference processors on random images of odd sizes: at most
one uint8 level (1/255) apart before normalisation, where the float sum lands on the other side of a
rounding boundary than PIL's fixed-point one (without the rounding: 1.12/255).

Inputs: HxW (grayscale), HxWx1, HxWx2 (gray + alpha), HxWx3, HxWx4 (RGBA); uint8 (0..255) or
float in [0, 1]; or a path. Alpha is composited onto white (transformers' ``convert_to_rgb``) or
black: ``rgb * a + background * (1 - a)``.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from pathlib import Path
from typing import Literal, Optional, Sequence, Tuple, Union

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from sculptjax.errors import ConfigError, InputError

__all__ = [
    "PreprocessSpec",
    "DINO_SPEC",
    "CLIP_SPEC",
    "VIT_PROCESSOR_SPEC",
    "dpt_spec",
    "to_rgb",
    "read_image",
    "pil_resize_matrix",
    "resize_crop",
    "normalize",
    "preprocess",
    "preprocess_batch",
]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
HALF = (0.5, 0.5, 0.5)


@dataclasses.dataclass(frozen=True)
class PreprocessSpec:
    """How one network wants its pixels.

    resize: 'shortest_edge' (short side -> ``size``, long side int(size * long / short)) or
      'exact' (-> ``size`` x ``size``, aspect not kept).
    crop: centre crop (h, w) after resizing, or None.
    resample: 'bicubic' or 'bilinear' (PIL filters).
    mean, std: per-channel normalisation after rescaling to [0, 1].
    background: what transparent pixels become, 'white' (transformers) or 'black'.
    pil_rounding: round the first resampling pass to 1/255 as a uint8 buffer would (straight-through
      gradient). Off by default: measured, it moves us further from the installed Pillow.
    uint8_output: round the resized image to 1/255 as the reference's uint8 result is (straight-through
      gradient, so it stays differentiable). On by default: it bounds the difference from the
      reference processors by one uint8 level.
    """

    size: int = 224
    resize: Literal["shortest_edge", "exact"] = "shortest_edge"
    crop: Optional[Tuple[int, int]] = (224, 224)
    resample: Literal["bicubic", "bilinear"] = "bicubic"
    mean: Tuple[float, float, float] = IMAGENET_MEAN
    std: Tuple[float, float, float] = IMAGENET_STD
    background: Literal["white", "black"] = "white"
    pil_rounding: bool = False
    uint8_output: bool = True

    def __post_init__(self):
        if self.resize not in ("shortest_edge", "exact"):
            raise ConfigError(f"PreprocessSpec.resize={self.resize!r}: use 'shortest_edge' or 'exact'")
        if self.resample not in ("bicubic", "bilinear"):
            raise ConfigError(f"PreprocessSpec.resample={self.resample!r}: use 'bicubic' or 'bilinear'")
        if self.background not in ("white", "black"):
            raise ConfigError(f"PreprocessSpec.background={self.background!r}: use 'white' or 'black'")

    def output_hw(self, h: int, w: int) -> Tuple[int, int]:
        return self.crop if self.crop is not None else self.resized_hw(h, w)

    def resized_hw(self, h: int, w: int) -> Tuple[int, int]:
        if self.resize == "exact":
            return (self.size, self.size)
        if h <= w:
            return (self.size, int(self.size * w / h))
        return (int(self.size * h / w), self.size)


#: DreamBooth's DINO protocol: resize (short side 256, bicubic), centre crop 224, ImageNet mean/std.
DINO_SPEC = PreprocessSpec(256, "shortest_edge", (224, 224), "bicubic", IMAGENET_MEAN, IMAGENET_STD)
#: CLIPImageProcessor defaults (openai/clip-vit-base-patch32).
CLIP_SPEC = PreprocessSpec(224, "shortest_edge", (224, 224), "bicubic", CLIP_MEAN, CLIP_STD)
#: ViTImageProcessor defaults (224 x 224 bilinear, mean = std = 0.5).
VIT_PROCESSOR_SPEC = PreprocessSpec(224, "exact", None, "bilinear", HALF, HALF)


def dpt_spec(size: int = 384) -> PreprocessSpec:
    """DPTImageProcessor for MiDaS: size x size bicubic (aspect not kept), mean = std = 0.5."""
    return PreprocessSpec(size, "exact", None, "bicubic", HALF, HALF)


# --------------------------------------------------------------------------------------------


def read_image(path) -> np.ndarray:
    """Read an image file as a uint8 (H, W, C) array (C = 1..4), raising InputError if unreadable."""
    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    if not p.is_file():
        raise InputError(f"image {p} does not exist")
    try:
        with Image.open(p) as im:
            im.load()
            if im.mode not in ("L", "LA", "RGB", "RGBA"):
                im = im.convert("RGBA" if "A" in im.getbands() or "transparency" in im.info else "RGB")
            arr = np.asarray(im)
    except (UnidentifiedImageError, OSError, ValueError) as e:
        raise InputError(f"cannot read image {p}: {e}") from None
    return arr if arr.ndim == 3 else arr[..., None]


def to_rgb(image, background: str = "white") -> np.ndarray:
    """Any supported image (array or path) -> float32 (H, W, 3) in [0, 1], alpha composited."""
    if isinstance(image, (str, Path)):
        image = read_image(image)
    if hasattr(image, "__array__") and not isinstance(image, np.ndarray):
        image = np.asarray(image)
    if not isinstance(image, np.ndarray):
        raise InputError(f"an image must be an array or a path, got {type(image).__name__}")
    if image.ndim == 2:
        image = image[..., None]
    if image.ndim != 3 or image.shape[-1] not in (1, 2, 3, 4):
        raise InputError(f"an image must be HxW, or HxWxC with C in 1..4; got shape {image.shape}")
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise InputError(f"image has zero size {image.shape[:2]}")
    if image.dtype == np.uint8:
        x = image.astype(np.float32) / 255.0
    elif np.issubdtype(image.dtype, np.floating):
        x = image.astype(np.float32)
        if not np.all(np.isfinite(x)):
            raise InputError("image has NaN or infinite values")
        if x.min() < -1e-6 or x.max() > 1 + 1e-6:
            raise InputError(f"float images must lie in [0, 1]; got [{x.min():.4g}, {x.max():.4g}]")
        x = np.clip(x, 0.0, 1.0)
    else:
        raise InputError(f"image dtype {image.dtype} is not uint8 or float")
    c = x.shape[-1]
    color = x[..., :1].repeat(3, -1) if c in (1, 2) else x[..., :3]
    if c in (2, 4):
        a = x[..., -1:]
        bg = 1.0 if background == "white" else 0.0
        color = color * a + np.float32(bg) * (1.0 - a)
    return np.ascontiguousarray(color, dtype=np.float32)


def pil_resize_matrix(n_in: int, n_out: int, resample: str) -> np.ndarray:
    """The (n_out, n_in) weights of PIL's antialiased resampling along one axis."""
    if resample == "bicubic":
        support, a = 2.0, -0.5

        def filt(x):
            x = np.abs(x)
            return np.where(x < 1, ((a + 2) * x - (a + 3)) * x * x + 1,
                            np.where(x < 2, (((x - 5) * x + 8) * x - 4) * a, 0.0))
    elif resample == "bilinear":
        support = 1.0

        def filt(x):
            return np.maximum(1.0 - np.abs(x), 0.0)
    else:
        raise ConfigError(f"resample {resample!r} is not 'bicubic' or 'bilinear'")
    scale = n_in / n_out
    fscale = max(scale, 1.0)
    sup = support * fscale
    m = np.zeros((n_out, n_in), np.float64)
    for o in range(n_out):
        center = (o + 0.5) * scale
        lo = max(int(center - sup + 0.5), 0)
        hi = min(int(center + sup + 0.5), n_in)
        xs = np.arange(lo, hi, dtype=np.float64)
        w = filt((xs - center + 0.5) / fscale)
        s = w.sum()
        m[o, lo:hi] = w / s if s != 0 else w
    return m.astype(np.float32)


def _crop_box(h: int, w: int, ch: int, cw: int) -> Tuple[int, int, int, int]:
    """transformers' centre crop: top-left offsets and the zero padding needed if the image is smaller."""
    ph, pw = max(ch - h, 0), max(cw - w, 0)
    top_pad, left_pad = -(-ph // 2), -(-pw // 2)
    top = (h - ch) // 2 + top_pad
    left = (w - cw) // 2 + left_pad
    return top, left, top_pad, left_pad


@partial(jax.jit, static_argnames=("spec",))
def resize_crop(rgb: Float[Array, "H W 3"], spec: PreprocessSpec) -> Float[Array, "h w 3"]:
    """Resize (PIL's filters and pass order, see the module doc) and centre crop; values in [0, 1]."""
    h, w = rgb.shape[:2]
    rh, rw = spec.resized_hw(h, w)
    hp = jax.lax.Precision.HIGHEST
    mw = jnp.asarray(pil_resize_matrix(w, rw, spec.resample)) if rw != w else None
    mh = jnp.asarray(pil_resize_matrix(h, rh, spec.resample)) if rh != h else None

    def pass_w(x):
        return jnp.clip(jnp.einsum("pw,hwc->hpc", mw, x, precision=hp), 0.0, 1.0)

    def pass_h(x):
        return jnp.clip(jnp.einsum("oh,hwc->owc", mh, x, precision=hp), 0.0, 1.0)

    def store8(x):  # PIL keeps the first pass in a uint8 buffer (straight-through gradient)
        return x + jax.lax.stop_gradient(jnp.floor(x * 255.0 + 0.5) / 255.0 - x) if spec.pil_rounding else x

    x = rgb
    if mw is not None and mh is not None:
        # the installed Pillow resamples a shrinking axis before a growing one (measured against
        # Image.resize); otherwise horizontal first, as upstream Pillow's ImagingResampleInner
        if rh < h and rw > w:
            x = pass_w(store8(pass_h(x)))
        else:
            x = pass_h(store8(pass_w(x)))
    elif mw is not None:
        x = pass_w(x)
    elif mh is not None:
        x = pass_h(x)
    if spec.uint8_output and (mw is not None or mh is not None):
        x = x + jax.lax.stop_gradient(jnp.floor(x * 255.0 + 0.5) / 255.0 - x)
    if spec.crop is not None:
        ch, cw = spec.crop
        top, left, tp, lp = _crop_box(rh, rw, ch, cw)
        if tp or lp:
            x = jnp.pad(x, ((tp, max(ch - rh, 0) - tp), (lp, max(cw - rw, 0) - lp), (0, 0)))
        x = x[top:top + ch, left:left + cw]
    return x


def normalize(x: Float[Array, "*B h w 3"], spec: PreprocessSpec) -> Float[Array, "*B h w 3"]:
    """(x - mean) / std per channel."""
    return (x - jnp.asarray(spec.mean, x.dtype)) / jnp.asarray(spec.std, x.dtype)


ImageLike = Union[np.ndarray, jax.Array, str, Path]


def preprocess(image: ImageLike, spec: PreprocessSpec) -> Float[Array, "h w 3"]:
    """One image (array or path) -> the network's normalised input (h, w, 3)."""
    return normalize(resize_crop(jnp.asarray(to_rgb(image, spec.background)), spec), spec)


def as_image_list(images, what: str = "images") -> list:
    """A single image, a batch array (B, H, W[, C]) or a sequence of images/paths -> list of images."""
    if isinstance(images, (str, Path)):
        return [images]
    if isinstance(images, (np.ndarray, jax.Array)) or hasattr(images, "__array__"):
        arr = np.asarray(images)
        if arr.ndim == 4:
            return list(arr)
        if arr.ndim in (2, 3):
            return [arr]
        raise InputError(f"{what}: expected an image (H, W[, C]) or a batch (B, H, W, C); got shape {arr.shape}")
    if isinstance(images, Sequence):
        if len(images) == 0:
            raise InputError(f"{what}: no images given")
        return list(images)
    raise InputError(f"{what}: cannot read images from a {type(images).__name__}")


def preprocess_batch(images, spec: PreprocessSpec) -> Float[Array, "B h w 3"]:
    """Images (batch array, list of arrays of any sizes, or paths) -> stacked network inputs."""
    return jnp.stack([preprocess(im, spec) for im in as_image_list(images)])
