"""Result tables in the layout of Image Sculpting's Table 1, plus the per-category breakdown.

Table 1 lists one row per method with DINO (up), CLIP-I (up) and D-RMSE (down), the similarities to
three decimals and D-RMSE to two. The breakdown repeats the three means for each SculptingBench
category (pose, rotation, translation, composition, carving, serial addition) and method.
:func:`write_tables` builds every file's text first and renames them into place only at the end,
so an error never leaves a partial table.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Dict, List, Sequence

from sculptjax.errors import InputError
from sculptjax.io.atomic import atomic_path, ensure_writable_dir

__all__ = ["CATEGORIES", "normalize_category", "rows_csv", "summarize", "summary_markdown",
           "summary_latex", "write_tables"]

CATEGORIES = ("pose", "rotation", "translation", "composition", "carving", "serial addition")
_COLS = (("dino", "DINO", "\u2191", 3), ("clip_i", "CLIP-I", "\u2191", 3), ("d_rmse", "D-RMSE", "\u2193", 2))


def normalize_category(c) -> str:
    """'Serial_Addition' / 'serial-addition' -> 'serial addition'; other names lower-cased."""
    s = " ".join(str(c or "uncategorized").strip().lower().replace("_", " ").replace("-", " ").split())
    return s or "uncategorized"


def _order(names: Sequence[str], canon: Sequence[str] = ()) -> List[str]:
    seen = list(dict.fromkeys(names))
    return [c for c in canon if c in seen] + [c for c in seen if c not in canon]


def _mean(vals):
    vals = [v for v in vals if v is not None and not (isinstance(v, float) and math.isnan(v))]
    return sum(vals) / len(vals) if vals else float("nan")


def summarize(rows: Sequence[Dict]) -> Dict[str, Dict]:
    """{'overall': {method: {metric: mean, 'n': count}}, 'by_category': {category: {method: ...}}}."""
    if not rows:
        raise InputError("no result rows to tabulate")
    methods = _order([str(r.get("method", "ours")) for r in rows])
    cats = _order([normalize_category(r.get("category")) for r in rows], CATEGORIES)
    metrics = [k for k, *_ in _COLS if any(k in r for r in rows)]

    def agg(sel):
        out = {"n": len(sel)}
        for k in metrics:
            out[k] = _mean([r.get(k) for r in sel])
        return out

    overall = {m: agg([r for r in rows if str(r.get("method", "ours")) == m]) for m in methods}
    by_cat = {}
    for c in cats:
        in_c = [r for r in rows if normalize_category(r.get("category")) == c]
        by_cat[c] = {m: agg([r for r in in_c if str(r.get("method", "ours")) == m])
                     for m in methods if any(str(r.get("method", "ours")) == m for r in in_c)}
    return {"overall": overall, "by_category": by_cat, "metrics": metrics}


def rows_csv(rows: Sequence[Dict]) -> str:
    """Per-example CSV: input, coarse, enhanced, category, method, then the metric columns."""
    metrics = [k for k, *_ in _COLS if any(k in r for r in rows)]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["input", "coarse", "enhanced", "category", "method"] + metrics)
    for r in rows:
        w.writerow([r.get("input", ""), r.get("coarse", ""), r.get("enhanced", ""),
                    normalize_category(r.get("category")), r.get("method", "ours")]
                   + [_fmt(r.get(k), 6) for k in metrics])
    return buf.getvalue()


def _fmt(v, d):
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{d}f}"


def summary_markdown(rows: Sequence[Dict]) -> str:
    """Table 1 (mean per method) and the per-category breakdown, as Markdown."""
    s = summarize(rows)
    cols = [c for c in _COLS if c[0] in s["metrics"]]
    head = "| Method | " + " | ".join(f"{n} {a}" for _, n, a, _ in cols) + " | N |"
    sep = "|---|" + "---:|" * (len(cols) + 1)
    out = ["## Table 1: SculptingBench", "", head, sep]
    for m, v in s["overall"].items():
        out.append(f"| {m} | " + " | ".join(_fmt(v[k], d) for k, _, _, d in cols) + f" | {v['n']} |")
    out += ["", "## Per category", "", "| Category | Method | " + " | ".join(f"{n} {a}" for _, n, a, _ in cols)
            + " | N |", "|---|---|" + "---:|" * (len(cols) + 1)]
    for c, per in s["by_category"].items():
        for m, v in per.items():
            out.append(f"| {c} | {m} | " + " | ".join(_fmt(v[k], d) for k, _, _, d in cols) + f" | {v['n']} |")
    return "\n".join(out) + "\n"


def _tex(s: str) -> str:
    for a, b in (("&", r"\&"), ("%", r"\%"), ("_", r"\_"), ("#", r"\#"), ("$", r"\$")):
        s = s.replace(a, b)
    return s


def summary_latex(rows: Sequence[Dict]) -> str:
    """Table 1 and the per-category breakdown as booktabs LaTeX tables."""
    s = summarize(rows)
    cols = [c for c in _COLS if c[0] in s["metrics"]]
    arrow = {"\u2191": r"$\uparrow$", "\u2193": r"$\downarrow$"}
    hdr = " & ".join(f"{n} {arrow[a]}" for _, n, a, _ in cols)
    out = [r"\begin{table}[t]", r"\centering", r"\begin{tabular}{l" + "c" * len(cols) + "}", r"\toprule",
           f"Method & {hdr} \\\\", r"\midrule"]
    for m, v in s["overall"].items():
        out.append(f"{_tex(m)} & " + " & ".join(_fmt(v[k], d) for k, _, _, d in cols) + r" \\")
    out += [r"\bottomrule", r"\end{tabular}", r"\caption{SculptingBench: DINO and CLIP-I (input vs. result), "
            r"D-RMSE (coarse vs. result depth).}", r"\label{tab:sculptingbench}", r"\end{table}", "",
            r"\begin{table}[t]", r"\centering", r"\begin{tabular}{ll" + "c" * len(cols) + "}", r"\toprule",
            f"Category & Method & {hdr} \\\\", r"\midrule"]
    for c, per in s["by_category"].items():
        for i, (m, v) in enumerate(per.items()):
            out.append(f"{_tex(c) if i == 0 else ''} & {_tex(m)} & "
                       + " & ".join(_fmt(v[k], d) for k, _, _, d in cols) + r" \\")
    out += [r"\bottomrule", r"\end{tabular}", r"\caption{SculptingBench per category.}",
            r"\label{tab:sculptingbench-categories}", r"\end{table}"]
    return "\n".join(out) + "\n"


def write_tables(rows: Sequence[Dict], out_dir) -> Dict[str, str]:
    """Write results.csv, table1.md and table1.tex into ``out_dir``, all or none.

    Returns {name: path}. All texts are built first; each file goes to a temporary name
    (``sculptjax.io.atomic.atomic_path``) and all are renamed into place only after every write
    succeeded.
    """
    import contextlib

    texts = {"results.csv": rows_csv(rows), "table1.md": summary_markdown(rows), "table1.tex": summary_latex(rows)}
    d = ensure_writable_dir(out_dir)
    with contextlib.ExitStack() as stack:
        for name, text in texts.items():
            tmp = stack.enter_context(atomic_path(d / name))
            tmp.write_text(text, encoding="utf-8")
    return {name: str(Path(d) / name) for name in texts}
