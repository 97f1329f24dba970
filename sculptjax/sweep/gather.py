"""Gather a sweep's results: one CSV, the paper's Table 1 layout (Markdown, LaTeX) and plots.

Table 1 of the paper has one row per method and the columns DINO (higher is better), CLIP-I
(higher is better) and D-RMSE (lower is better); the tables come from ``sculptjax.metrics.tables``
(overall and per SculptingBench category). Failed runs appear in the CSV with their error and are
left out of the means (the table says how many runs each mean covers).
"""

from __future__ import annotations

import csv
import io
import math
from collections import defaultdict
from pathlib import Path
from typing import Dict, List

from sculptjax.io.atomic import atomic_path

__all__ = ["write_outputs", "results_csv", "table1", "METRICS"]

METRICS = (("dino", "DINO"), ("clip_i", "CLIP-I"), ("d_rmse", "D-RMSE"))


def _knob_keys(results: List[dict]) -> List[str]:
    keys = []
    for r in results:
        for k in r.get("knobs", {}):
            if k not in keys:
                keys.append(k)
    return keys


def results_csv(results: List[dict]) -> str:
    """One row per run (in the given order): ids, case, category, method, knobs, status, metrics."""
    knobs = _knob_keys(results)
    cols = ["run_id", "case", "category", "method", *knobs, "status", *[m for m, _ in METRICS], "error"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in results:
        m = r.get("metrics", {}) or {}
        w.writerow([r["run_id"], r["case"], r.get("category", ""), r["method"],
                    *[r.get("knobs", {}).get(k, "") for k in knobs], r["status"],
                    *[_num(m.get(k)) for k, _ in METRICS], r.get("error", "")])
    return buf.getvalue()


def _num(x) -> str:
    return "" if x is None else f"{float(x):.6f}"


def _metric_rows(results: List[dict]) -> List[dict]:
    rows = []
    for r in results:
        if r["status"] != "ok":
            continue
        m = r.get("metrics") or {}
        row = {"method": r["method"], "category": r.get("category", "")}
        row.update({k: float(m[k]) for k, _ in METRICS if m.get(k) is not None and math.isfinite(float(m[k]))})
        rows.append(row)
    return rows


def table1(results: List[dict], fmt: str = "markdown") -> str:
    """The paper's Table 1 (mean per method) and its per-category breakdown, over the ok runs.

    Uses ``sculptjax.metrics.tables`` so that ``sculptjax eval`` and sweeps print the same layout.
    """
    from sculptjax.metrics.tables import summary_latex, summary_markdown

    if fmt not in ("markdown", "latex"):
        raise ValueError(f"fmt must be 'markdown' or 'latex', got {fmt!r}")
    rows = [r for r in _metric_rows(results) if any(k in r for k, _ in METRICS)]
    if not rows:
        note = "no run of this sweep produced metrics (see results.csv for statuses and errors)"
        return f"_{note}_\n" if fmt == "markdown" else f"% {note}\n"
    return summary_markdown(rows) if fmt == "markdown" else summary_latex(rows)


def _plots(root: Path, results: List[dict]) -> Dict[str, str]:
    """metric vs each swept knob (mean over cases), one PNG per knob."""
    knobs = _knob_keys(results)
    ok = [r for r in results if r["status"] == "ok" and r.get("metrics")]
    if not knobs or not ok:
        return {}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = {}
    for knob in knobs:
        fig, axes = plt.subplots(1, len(METRICS), figsize=(4 * len(METRICS), 3.2))
        for ax, (k, name) in zip(axes, METRICS):
            by_v = defaultdict(list)
            for r in ok:
                v = r.get("knobs", {}).get(knob)
                if v is not None and r["metrics"].get(k) is not None:
                    by_v[v].append(float(r["metrics"][k]))
            categorical = False
            try:
                xs = sorted(by_v, key=float)
                xv = [float(x) for x in xs]
            except ValueError:
                xs, categorical = sorted(by_v), True
                xv = list(range(len(xs)))
            ax.plot(xv, [sum(by_v[x]) / len(by_v[x]) for x in xs], "o-")
            ax.set_xlabel(knob)
            ax.set_title(name)
            if categorical:
                ax.set_xticks(xv, xs)
        fig.tight_layout()
        path = root / f"plot_{knob.replace('.', '_')}.png"
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=100)
        plt.close(fig)
        out[knob] = str(path)
    return out


def write_outputs(root, results: List[dict], spec=None) -> Dict[str, str]:
    """Write results.csv, table1.md, table1.tex and the knob plots into the sweep's run root."""
    root = Path(root)
    files = {}
    for name, text in (("results.csv", results_csv(results)), ("table1.md", table1(results, "markdown")),
                       ("table1.tex", table1(results, "latex"))):
        with atomic_path(root / name) as tmp:
            tmp.write_text(text)
        files[name] = str(root / name)
    files.update(_plots(root, results))
    return files
