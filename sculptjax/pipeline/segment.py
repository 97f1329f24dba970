"""Object masks: Segment Anything with a prompt, or a classical mask for a clean background.

Classical (no network): the background colour is the median of the image border; pixels whose
colour distance to it is above an Otsu threshold are foreground; the largest connected component
is kept and its holes filled. SAM (``sculptjax.models.sam``): the photo is embedded once and
prompted with points and/or a box; without a prompt, the box of the classical mask when it finds
an object, else the image centre as a point. One point alone is ambiguous (a part or the whole),
so SAM is asked for its three masks and the highest predicted IoU wins; a box, or several points,
pins the object down and SAM gives one mask (its own advice: multimask output for one point
only). ``object_mask`` picks the method the pipeline's ``mask`` config asks for.
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict, Optional, Tuple

import numpy as np
from jaxtyping import Float
from scipy import ndimage
from skimage.filters import threshold_otsu

from sculptjax.errors import ConfigError, InputError, MissingWeightsError

__all__ = ["segment_clean_background", "segment", "default_prompt", "mask_box", "find_sam", "object_mask",
           "check_prompt", "wants_multimask", "MASK_METHODS"]

# 'segment' is the former name of 'classical'
MASK_METHODS = ("auto", "given", "alpha", "sam", "classical", "segment")


def segment_clean_background(image: np.ndarray, border: int = 4, min_fraction: float = 0.002) -> np.ndarray:
    """(H, W, 3) image in [0, 1] -> (H, W) float32 mask of the object on a clean background."""
    img = np.asarray(image, np.float32)
    if img.ndim != 3 or img.shape[2] != 3:
        raise InputError(f"segmentation needs an (H, W, 3) image, got {img.shape}")
    H, W = img.shape[:2]
    b = max(1, min(border, H // 4, W // 4))
    ring = np.concatenate([img[:b].reshape(-1, 3), img[-b:].reshape(-1, 3),
                           img[:, :b].reshape(-1, 3), img[:, -b:].reshape(-1, 3)])
    bg = np.median(ring, 0)
    dist = np.linalg.norm(img - bg, axis=-1)
    if float(dist.max() - dist.min()) < 1e-3:
        raise InputError("the image is uniform: no object to segment")
    fg = dist > max(threshold_otsu(dist), 0.05)
    fg = ndimage.binary_opening(fg, iterations=1)
    labels, n = ndimage.label(fg)
    if n == 0:
        raise InputError("no object found against the background")
    sizes = ndimage.sum(fg, labels, range(1, n + 1))
    keep = labels == (1 + int(np.argmax(sizes)))
    if keep.mean() < min_fraction:
        raise InputError(f"the object found covers only {keep.mean():.2%} of the image")
    return ndimage.binary_fill_holes(keep).astype(np.float32)


def mask_box(mask: np.ndarray) -> Tuple[float, float, float, float]:
    """(x0, y0, x1, y1): the first and last column and row of a non-empty (H, W) mask."""
    rows, cols = np.nonzero(np.asarray(mask) > 0.5)
    if len(rows) == 0:
        raise InputError("the mask is empty: it has no box")
    return float(cols.min()), float(rows.min()), float(cols.max()), float(rows.max())


def _numbers(v) -> str:
    return "[" + ", ".join(f"{float(x):g}" for x in v) + "]"


def check_prompt(point, box, size: Tuple[int, int], names: Tuple[str, str] = ("point", "box")) -> None:
    """Raise InputError unless ``point`` (x, y) and ``box`` (x0, y0, x1, y1), each None or pixels of
    a photo of ``size`` (H, W), are finite numbers inside it with x0 <= x1, y0 <= y1; ``names``
    are how the user spelled the two (option or config key), for the message."""
    H, W = size
    for v, name, n in ((point, names[0], 2), (box, names[1], 4)):
        if v is None:
            continue
        a = np.asarray(v, np.float64).reshape(-1)
        if a.shape != (n,):
            raise InputError(f"{name} {list(v)} must have {n} numbers (pixels of the photo, x = column)")
        if not np.isfinite(a).all():
            raise InputError(f"{name} {_numbers(a)} must be finite numbers (pixels of the photo)")
        xs, ys = a[0::2], a[1::2]
        if (xs < 0).any() or (ys < 0).any() or (xs > W).any() or (ys > H).any() or (
                n == 2 and (a[0] >= W or a[1] >= H)):
            raise InputError(f"{name} {_numbers(a)} lies outside the {W}x{H} photo "
                             f"(x in [0, {W}), y in [0, {H}), x = column)")
        if n == 4 and (a[2] < a[0] or a[3] < a[1]):
            raise InputError(f"{name} {_numbers(a)} has x1 < x0 or y1 < y0: give x0,y0,x1,y1 with the "
                             "top-left corner first")


def wants_multimask(points, box) -> bool:
    """Whether SAM should give its three masks (one point alone, no box) or one (anything more)."""
    return box is None and points is not None and len(np.asarray(points).reshape(-1, 2)) == 1


def default_prompt(image: Float[np.ndarray, "H W 3"]) -> Dict[str, list]:
    """SAM's prompt when none is given: {'box': the classical mask's box} when that finds an
    object, else {'points': [[W / 2, H / 2]], 'labels': [1]}."""
    try:
        return {"box": list(mask_box(segment_clean_background(image)))}
    except InputError:
        H, W = np.asarray(image).shape[:2]
        return {"points": [[W / 2.0, H / 2.0]], "labels": [1]}


def segment(image: Float[np.ndarray, "H W 3"], points=None, labels=None, box=None, *, sam,
            embedding=None) -> Tuple[Float[np.ndarray, "H W"], float]:
    """A SAM object mask of a photo -> ((H, W) float32 mask in {0, 1}, its predicted IoU).

    image in [0, 1]; points (n, 2) (x = column, y = row, pixels) with labels (n,) (1 object,
    0 background; default all 1) and/or box (x0, y0, x1, y1); none: :func:`default_prompt`.
    ``sam``: a loaded ``sculptjax.models.sam.Sam``; ``embedding``: the photo's
    ``embed_image(sam, image)`` to reuse across prompts (computed here when None). For one point
    alone, of SAM's three masks the one with the highest predicted IoU; for a box or several
    points, SAM's single mask (:func:`wants_multimask`); thresholded at the processor's
    ``mask_threshold``.
    """
    from sculptjax.models.sam import embed_image, predict_masks

    img = np.asarray(image, np.float32)
    if points is None and box is None:
        prompt = default_prompt(img)
        points, labels, box = prompt.get("points"), prompt.get("labels"), prompt.get("box")
    emb = embed_image(sam, img) if embedding is None else embedding
    if tuple(emb.size) != img.shape[:2]:
        raise InputError(f"the embedding is of a {emb.size[1]}x{emb.size[0]} image, not this {img.shape[1]}x{img.shape[0]} one")
    logits, iou = predict_masks(sam, emb, points, labels, box, multimask=wants_multimask(points, box))
    best = int(np.argmax(np.asarray(iou)))
    mask = (np.asarray(logits[best]) > sam.processor.mask_threshold).astype(np.float32)
    return mask, float(iou[best])


def find_sam(weights: Optional[str] = None) -> Optional[Path]:
    """The SAM folder to use: ``weights`` (a folder or cached repo id; MissingWeightsError when it
    is not there), else the first of ``models.sam.SAM_REPO_IDS`` in the local Hugging Face cache,
    else None."""
    from sculptjax.io.weights import resolve_model_dir
    from sculptjax.models.sam import SAM_REPO_IDS

    if weights:
        folder = resolve_model_dir(str(weights))
        if not (folder / "config.json").is_file():
            raise MissingWeightsError(f"{folder} has no config.json: not a transformers SamModel folder")
        return folder
    for repo in SAM_REPO_IDS:
        try:
            folder = resolve_model_dir(repo)
        except MissingWeightsError:
            continue
        if (folder / "config.json").is_file():
            return folder
    return None


def object_mask(cfg, image: Float[np.ndarray, "H W 3"], *, given: Optional[np.ndarray] = None,
                alpha: Optional[np.ndarray] = None) -> Tuple[np.ndarray, dict]:
    """The object mask the pipeline's ``mask`` config (``MaskConfig``) asks for -> (mask, record).

    'given': the case's mask; 'alpha': the image's alpha; 'sam': SAM prompted with ``cfg.point``
    and/or ``cfg.box`` (default prompt without), from ``cfg.weights`` or a found SAM folder;
    'classical' (formerly 'segment'): :func:`segment_clean_background`; 'auto': given, else alpha,
    else SAM when a folder is found, else classical. The record says which method ran (and for SAM
    the folder, the prompt and the predicted IoU).
    """
    method = cfg.method
    if method not in MASK_METHODS:
        raise ConfigError(f"mask.method={method!r} is not one of {list(MASK_METHODS)}")
    if method in ("auto", "given") and given is not None:
        return given, {"method": "given"}
    if method in ("auto", "alpha") and alpha is not None:
        return alpha, {"method": "alpha"}
    if method in ("given", "alpha"):
        raise InputError(f"mask.method={method!r} but the case has no mask file and the image no alpha; "
                         "give --mask, an RGBA image, or mask.method=sam / classical")
    for key, n in (("point", 2), ("box", 4)):
        v = getattr(cfg, key)
        if v is not None and len(v) != n:
            raise ConfigError(f"mask.{key}={list(v)} must have {n} numbers (pixels of the photo, x = column)")
    check_prompt(cfg.point, cfg.box, np.asarray(image).shape[:2], names=("mask.point", "mask.box"))
    folder = find_sam(cfg.weights) if method in ("auto", "sam") else None
    if folder is None and method == "auto" and (cfg.point is not None or cfg.box is not None):
        method = "sam"  # a prompt asks for SAM: say that its weights are missing rather than ignore it
    if method == "sam" and folder is None:
        from sculptjax.models.sam import SAM_REPO_IDS

        raise MissingWeightsError(f"mask.method=sam but no SAM folder was found: set mask.weights to a transformers "
                                  f"SamModel folder, or place one of {', '.join(SAM_REPO_IDS)} in the local Hugging "
                                  "Face cache (or use mask.method=classical)")
    if folder is None:
        try:
            return segment_clean_background(image), {"method": "classical"}
        except InputError as e:
            raise InputError(f"{e}: give the object's mask (--mask, or an RGBA photo), or SAM weights "
                             "(mask.weights) and a prompt (mask.point / mask.box)") from None
    from sculptjax.models.sam import load_sam

    prompt = {}
    if cfg.point is not None:
        prompt.update(points=[list(map(float, cfg.point))], labels=[1])
    if cfg.box is not None:
        prompt["box"] = list(map(float, cfg.box))
    prompt = prompt or default_prompt(image)
    sam = load_sam(folder, dtype=getattr(cfg, "precision", None) or "auto")
    m, iou = segment(image, prompt.get("points"), prompt.get("labels"), prompt.get("box"), sam=sam)
    return m, {"method": "sam", "weights": str(folder), "prompt": prompt, "iou": iou}
