"""Timing helpers shared by the benchmarks."""

from __future__ import annotations

import statistics
import time
from typing import Callable, List, Sequence


def median_time(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time (s) of ``fn()`` over ``repeats`` calls after one warm-up call (compilation)."""
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def interleaved_median_times(fns: Sequence[Callable[[], object]], repeats: int, settle: int = 1) -> List[float]:
    """Median wall times (s) of several functions timed in turn, round after round, after one
    warm-up call each: a load that changes during the run hits all of them alike, so their ratios
    are steadier than those of back-to-back ``median_time`` calls.

    Each turn first makes ``settle`` untimed calls of the function about to be timed. Without them
    a function is timed while the previous one's worker threads still spin: torch's OpenMP pool
    busy-waits for a while after every parallel region, and on 2 cores an XLA matmul timed right
    after a torch call measured 12.6 ms against 8.0 ms when it followed itself (1576x1536x384).
    """
    for fn in fns:
        fn()
    ts: List[List[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for fn, t_list in zip(fns, ts):
            for _ in range(settle):
                fn()
            t = time.perf_counter()
            fn()
            t_list.append(time.perf_counter() - t)
    return [statistics.median(t_list) for t_list in ts]
