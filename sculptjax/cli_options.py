"""Validated option types for the ``sculptjax`` subcommands (argparse ``type=`` callables).

A bad value fails where it is parsed, as argparse's one-line usage error naming the option:
``sculptjax render: error: argument --distance: must be a finite number > 0, got 'nan'``.
"""

from __future__ import annotations

import argparse
import math

__all__ = ["finite_float", "positive_int", "add_precision_option"]


def finite_float(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
                 hi_open: bool = False):
    """An argparse type: a finite float in [lo, hi] (``lo_open``/``hi_open`` exclude the ends)."""
    lo_s = "" if lo is None else f"{'>' if lo_open else '>='} {lo:g}"
    hi_s = "" if hi is None else f"{'<' if hi_open else '<='} {hi:g}"
    want = "a finite number" + (" " + " and ".join(s for s in (lo_s, hi_s) if s) if lo_s or hi_s else "")

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {want}, got {text!r}") from None
        if not math.isfinite(v) or (lo is not None and (v < lo or (lo_open and v == lo))) or \
                (hi is not None and (v > hi or (hi_open and v == hi))):
            raise argparse.ArgumentTypeError(f"must be {want}, got {text!r}")
        return v

    parse.__name__ = "finite_float"
    return parse


def positive_int(lo: int = 1, hi: int | None = None):
    """An argparse type: an integer in [lo, hi]."""
    want = f"an integer >= {lo}" + (f" and <= {hi}" if hi is not None else "")

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {want}, got {text!r}") from None
        if v < lo or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"must be {want}, got {text!r}")
        return v

    parse.__name__ = "positive_int"
    return parse


PRECISION_CHOICES = ("auto", "fp32", "bf16", "fp16")  # sculptjax.precision.PRECISION_NAMES, without importing jax


def add_precision_option(p, default: str | None = "auto", what: str = "the networks") -> None:
    """``--precision auto|fp32|bf16|fp16`` on parser ``p`` (``sculptjax.precision``; auto: bf16 on a
    GPU or TPU, fp32 on the CPU)."""
    shown = "the config's" if default is None else default
    p.add_argument("--precision", choices=PRECISION_CHOICES, default=default,
                   help=f"dtype of {what} (auto: bf16 on a GPU/TPU, fp32 on the CPU; default {shown})")
