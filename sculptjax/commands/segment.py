"""`sculptjax segment`: an object mask of a photo with Segment Anything (or the classical method)."""

from __future__ import annotations

import re
from typing import List, Optional

# Decoding and segmenting take about MIB_PER_MEGAPIXEL of memory per megapixel of the photo
# beside ~0.4 GiB of start-up (python -m benchmarks.cli_memory: 4 MP 0.7 GiB, 36 MP 2.9 GiB); the
# cap keeps a stray panorama from taking the machine.
DEFAULT_MAX_MEGAPIXELS = 40
MIB_PER_MEGAPIXEL = 75


def parse_numbers(text: Optional[str], n: int, flag: str) -> Optional[List[float]]:
    """'X,Y' -> [x, y] (n finite numbers, comma-separated) for the option ``flag``; None stays None."""
    import math

    from sculptjax.errors import InputError

    if text is None:
        return None
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != n:
        raise InputError(f"{flag} {text!r}: expected {n} comma-separated numbers, e.g. {flag} "
                         f"{','.join(['10'] * n)} (pixels of the input image, x = column)")
    if not all(math.isfinite(v) for v in vals):
        raise InputError(f"{flag} {text}: the numbers must be finite (pixels of the input image)")
    return vals


def add_parser(sub) -> None:
    from sculptjax.cli_options import add_precision_option, finite_float

    p = sub.add_parser(
        "segment", help="mask the object of a photo with Segment Anything (or the classical method)",
        description="Write OUT/mask.png (0/255, the input's size), OUT/overlay.png and OUT/segment.json "
                    "(method, prompt, iou). Prompts are pixels of the input image (x = column, y = row); "
                    "without one, SAM is prompted with the box of the classical clean-background mask "
                    "when that finds an object, else with the image centre. Without --weights a SAM "
                    "folder in the local Hugging Face cache (facebook/sam-vit-huge, -large, -base) is "
                    "used, else the classical method; the output says which ran. A prompt needs SAM. "
                    f"Memory grows with the photo, about {MIB_PER_MEGAPIXEL} MiB per megapixel beside the "
                    "model (a 36-megapixel photo: 2.9 GiB and 100 s on 2 cores, classical method); "
                    "SAM itself sees the photo at 1024 pixels on its longest side.")
    p.add_argument("image", help="the photo")
    p.add_argument("--point", default=None, metavar="X,Y", help="a point on the object")
    p.add_argument("--box", default=None, metavar="X0,Y0,X1,Y1", help="a box around the object")
    p.add_argument("--weights", default=None, metavar="SAM_DIR",
                   help="a transformers SamModel folder (or a repo id in the local cache)")
    p.add_argument("--max-megapixels", type=finite_float(0, lo_open=True), default=DEFAULT_MAX_MEGAPIXELS, metavar="MP",
                   help=f"refuse a photo larger than this before decoding it (default {DEFAULT_MAX_MEGAPIXELS}: "
                        f"about {DEFAULT_MAX_MEGAPIXELS * MIB_PER_MEGAPIXEL / 1024:.0f} GiB)")
    add_precision_option(p, "auto", "SAM's image encoder")
    p.add_argument("--out", required=True, help="output folder (created only once the mask is made)")
    # '--point -5,10' is a value, not an option: a comma-separated list of numbers may start with '-'
    if hasattr(p, "_negative_number_matcher"):
        p._negative_number_matcher = re.compile(r"^-\d+$|^-\d*\.\d+$|^-[\d.eE+-]*(,[-\d.eE+]*)+$")
    p.set_defaults(func=run)


def _check_image_file(path: str, max_megapixels: float):
    """The photo's path, checked before decoding: a file, an image, at most ``max_megapixels``."""
    from pathlib import Path

    from PIL import Image, UnidentifiedImageError

    from sculptjax.errors import InputError

    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p} is a folder; give the photo's file")
    if not p.is_file():
        raise InputError(f"image file {p} does not exist")
    try:
        with Image.open(p) as im:
            w, h = im.size
    except (UnidentifiedImageError, OSError, ValueError, Image.DecompressionBombError):
        return p  # load_image says what is wrong with it
    if w * h > max_megapixels * 1e6:
        raise InputError(f"{p} is {w}x{h} ({w * h / 1e6:.0f} megapixels), more than --max-megapixels "
                         f"{max_megapixels:g} (about {MIB_PER_MEGAPIXEL} MiB per megapixel): shrink it, or raise "
                         "--max-megapixels")
    return p


def _mask(args, rgb, point, box, precision: str):
    """(mask (H, W) in {0, 1}, record) for the prompts, with SAM when a folder is found."""
    import numpy as np

    from sculptjax.errors import InputError, MissingWeightsError
    from sculptjax.pipeline.segment import default_prompt, find_sam, segment, segment_clean_background

    folder = find_sam(args.weights)
    if folder is None and (point is not None or box is not None):
        from sculptjax.models.sam import SAM_REPO_IDS

        raise MissingWeightsError(f"--point / --box prompt SAM, but no SAM folder was found: give --weights "
                                  f"SAM_DIR (a transformers SamModel folder), or place one of "
                                  f"{', '.join(SAM_REPO_IDS)} in the local Hugging Face cache")
    if folder is None:
        try:
            return segment_clean_background(rgb), {"method": "classical"}
        except InputError as e:
            raise InputError(f"{e} (the classical method, no SAM folder found): give --weights SAM_DIR and "
                             "--point X,Y or --box X0,Y0,X1,Y1") from None
    from sculptjax.models.sam import load_sam

    prompt = {}
    if point is not None:
        prompt.update(points=[point], labels=[1])
    if box is not None:
        prompt["box"] = box
    prompt = prompt or default_prompt(rgb)
    sam = load_sam(folder, dtype=precision)
    m, iou = segment(rgb, prompt.get("points"), prompt.get("labels"), prompt.get("box"), sam=sam)
    if not np.any(m > 0.5):
        raise InputError(f"SAM found no object for the prompt {prompt}: try another --point or --box")
    return m, {"method": "sam", "weights": str(folder), "prompt": prompt, "iou": iou}


def run(args) -> int:
    import json

    import numpy as np

    from sculptjax.errors import InputError
    from sculptjax.io import atomic_output_set, atomic_path, check_output_dir, load_image, save_image
    from sculptjax.pipeline.segment import check_prompt
    from sculptjax.precision import resolve_precision

    point = parse_numbers(args.point, 2, "--point")
    box = parse_numbers(args.box, 4, "--box")
    path = _check_image_file(args.image, args.max_megapixels)
    check_output_dir(args.out)
    rgb, _ = load_image(path)
    check_prompt(point, box, rgb.shape[:2], names=("--point", "--box"))
    precision = resolve_precision(args.precision).name
    m, how = _mask(args, rgb, point, box, precision)
    m = (np.asarray(m) > 0.5).astype(np.float32)
    record = {"method": how["method"], "prompt": how.get("prompt"), "iou": how.get("iou"),
              "weights": how.get("weights"), "area": float(m.mean()),
              "precision": precision if how["method"] == "sam" else None}
    tint = np.array([1.0, 0.2, 0.2], np.float32)
    with atomic_output_set(args.out) as stage:
        save_image(stage / "mask.png", (m * 255).astype(np.uint8))
        save_image(stage / "overlay.png", np.where(m[..., None] > 0, 0.5 * rgb + 0.5 * tint, 0.6 * rgb))
        with atomic_path(stage / "segment.json") as tmp:
            tmp.write_text(json.dumps(record, indent=2))
    out = args.out
    which = f"SAM ({how['weights']})" if how["method"] == "sam" else "the classical clean-background method (no SAM folder found)"
    iou = f", predicted IoU {how['iou']:.3f}" if how.get("iou") is not None else ""
    print(f"segmented with {which}{iou}: wrote {out}/mask.png, overlay.png, segment.json")
    return 0
