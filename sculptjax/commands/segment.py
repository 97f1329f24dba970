"""`sculptjax segment`: an object mask of a photo with Segment Anything (or the classical method)."""

from __future__ import annotations

from typing import List, Optional

from sculptjax.cli_options import add_precision_option


def parse_numbers(text: Optional[str], n: int, flag: str) -> Optional[List[float]]:
    """'X,Y' -> [x, y] (n numbers, comma-separated) for the option ``flag``; None stays None."""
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
    return vals


def add_parser(sub) -> None:
    p = sub.add_parser(
        "segment", help="mask the object of a photo with Segment Anything (or the classical method)",
        description="Write OUT/mask.png (0/255, the input's size), OUT/overlay.png and OUT/segment.json "
                    "(method, prompt, iou). Prompts are pixels of the input image (x = column, y = row); "
                    "without one, SAM is prompted with the box of the classical clean-background mask "
                    "when that finds an object, else with the image centre. Without --weights a SAM "
                    "folder in the local Hugging Face cache (facebook/sam-vit-huge, -large, -base) is "
                    "used, else the classical method; the output says which ran.")
    p.add_argument("image", help="the photo")
    p.add_argument("--point", default=None, metavar="X,Y", help="a point on the object")
    p.add_argument("--box", default=None, metavar="X0,Y0,X1,Y1", help="a box around the object")
    p.add_argument("--weights", default=None, metavar="SAM_DIR",
                   help="a transformers SamModel folder (or a repo id in the local cache)")
    add_precision_option(p, "auto", "SAM's image encoder")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    from pathlib import Path

    import numpy as np

    from sculptjax.errors import InputError
    from sculptjax.io import atomic_path, ensure_writable_dir, load_image, save_image
    from sculptjax.pipeline.config import MaskConfig
    from sculptjax.pipeline.segment import object_mask
    from sculptjax.precision import resolve_precision

    point = parse_numbers(args.point, 2, "--point")
    box = parse_numbers(args.box, 4, "--box")
    if not Path(args.image).is_file():
        raise InputError(f"image file {args.image} does not exist")
    rgb, _ = load_image(args.image)
    out = ensure_writable_dir(args.out)
    method = "sam" if (args.weights or point or box) else "auto"
    precision = resolve_precision(args.precision).name
    m, how = object_mask(MaskConfig(method=method, weights=args.weights, point=point, box=box, precision=precision),
                         rgb)
    m = (np.asarray(m) > 0.5).astype(np.float32)
    save_image(out / "mask.png", (m * 255).astype(np.uint8))
    tint = np.array([1.0, 0.2, 0.2], np.float32)
    save_image(out / "overlay.png", np.where(m[..., None] > 0, 0.5 * rgb + 0.5 * tint, 0.6 * rgb))
    record = {"method": how["method"], "prompt": how.get("prompt"), "iou": how.get("iou"),
              "weights": how.get("weights"), "area": float(m.mean()),
              "precision": precision if how["method"] == "sam" else None}
    with atomic_path(out / "segment.json") as tmp:
        tmp.write_text(json.dumps(record, indent=2))
    which = f"SAM ({how['weights']})" if how["method"] == "sam" else "the classical clean-background method (no SAM folder found)"
    iou = f", predicted IoU {how['iou']:.3f}" if how.get("iou") is not None else ""
    print(f"segmented with {which}{iou}: wrote {out}/mask.png, overlay.png, segment.json")
    return 0
