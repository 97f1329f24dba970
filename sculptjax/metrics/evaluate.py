"""All three SculptingBench metrics over a list of examples, each network loaded once.

An example is (input, coarse, enhanced[, category[, method]]): DINO and CLIP-I compare the input
photo with the enhanced (edited) image, D-RMSE compares the depth of the coarse rendering with
that of the enhanced image (Image Sculpting, Table 1; the "coarse rendering" row uses the coarse
image as the enhanced one, hence its D-RMSE of 0).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Dict, List, Sequence

import numpy as np

from sculptjax.errors import InputError
from sculptjax.metrics.d_rmse import SCALINGS, depth_rmse
from sculptjax.metrics.handles import depth_batch, embed_batch, resolve
from sculptjax.metrics.pairs import cosine_similarity, prepare
from sculptjax.metrics.preprocess import to_rgb

__all__ = ["Example", "evaluate", "as_examples", "METRICS"]

METRICS = ("dino", "clip_i", "d_rmse")


@dataclasses.dataclass(frozen=True)
class Example:
    """One evaluated edit. Images are arrays or paths; ``method`` names the table row."""

    input: object
    coarse: object
    enhanced: object
    category: str = "uncategorized"
    method: str = "ours"


def as_examples(pairs) -> List[Example]:
    """Accept Examples, dicts with those keys, or tuples (input, coarse, enhanced[, category[, method]])."""
    out = []
    for i, p in enumerate(pairs):
        if isinstance(p, Example):
            out.append(p)
        elif isinstance(p, dict):
            missing = [k for k in ("input", "coarse", "enhanced") if k not in p]
            if missing:
                raise InputError(f"example {i} lacks {', '.join(missing)}")
            extra = set(p) - {"input", "coarse", "enhanced", "category", "method"}
            if extra:
                raise InputError(f"example {i} has unknown field(s) {', '.join(sorted(extra))}")
            out.append(Example(**p))
        elif isinstance(p, (tuple, list)) and 3 <= len(p) <= 5:
            out.append(Example(*p))
        else:
            raise InputError(f"example {i} must be (input, coarse, enhanced[, category[, method]]) "
                             f"or a dict with those keys")
    if not out:
        raise InputError("no examples to evaluate")
    return out


def _name(x) -> str:
    return str(x) if isinstance(x, (str, Path)) else f"<array {tuple(np.shape(x))}>"


def evaluate(pairs: Sequence, *, dino=None, clip=None, midas=None, depth_scaling: str = "raw",
             background: str = "white", metrics: Sequence[str] = METRICS,
             batch_size: int = 8, allow_pickle: bool = False, precision="fp32") -> List[Dict[str, object]]:
    """Compute DINO, CLIP-I and D-RMSE for every example; one model load per network.

    pairs: examples (see :func:`as_examples`). dino / clip / midas: as the ``model`` argument of
    the single metrics (None: the default repo ids in the local HF cache); ``allow_pickle`` lets
    folders with only ``pytorch_model.bin`` load; ``precision`` (default fp32, so that scores stay
    comparable) the dtype the networks given as folders load and compute in. Every image is read
    and checked before any network runs, so a bad file fails fast with its name.
    Returns one dict per example: input, coarse, enhanced, category, method and the metric values.
    """
    unknown = set(metrics) - set(METRICS)
    if unknown:
        raise InputError(f"unknown metric(s) {', '.join(sorted(unknown))}; known: {', '.join(METRICS)}")
    if depth_scaling not in SCALINGS:
        raise InputError(f"depth scaling {depth_scaling!r} is not one of {', '.join(SCALINGS)}")
    ex = as_examples(pairs)
    rgb = {k: [to_rgb(getattr(e, k), background) for e in ex] for k in ("input", "coarse", "enhanced")}
    rows = [dict(input=_name(e.input), coarse=_name(e.coarse), enhanced=_name(e.enhanced),
                 category=e.category, method=e.method) for e in ex]
    for kind, key in (("dino", "dino"), ("clip", "clip_i")):
        if key not in metrics:
            continue
        m = resolve(dino if kind == "dino" else clip, kind, background, allow_pickle, precision)
        # Each side in its own batches, as in dino_score / clip_i_score (same values bit for bit).
        ea = embed_batch(m, prepare(rgb["input"], m.spec), batch_size)
        eb = embed_batch(m, prepare(rgb["enhanced"], m.spec), batch_size)
        for r, v in zip(rows, cosine_similarity(ea, eb)):
            r[key] = float(v)
    if "d_rmse" in metrics:
        m = resolve(midas, "midas", background, allow_pickle, precision)
        dc = depth_batch(m, prepare(rgb["coarse"], m.spec), batch_size)
        de = depth_batch(m, prepare(rgb["enhanced"], m.spec), batch_size)
        for r, v in zip(rows, np.asarray(depth_rmse(dc, de, depth_scaling))):
            r["d_rmse"] = float(v)
    return rows
