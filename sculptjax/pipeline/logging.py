"""Run logs: losses and metrics as CSV in the run folder, TensorBoard events when tensorboardX is
installed (``pip install 'sculptjax[tensorboard]'``)."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Dict, List, Sequence

from sculptjax.io.atomic import atomic_path

__all__ = ["write_csv", "write_losses", "write_scalars_tensorboard", "tensorboard_available"]


def write_csv(path, rows: Sequence[Dict], columns: Sequence[str] | None = None) -> Path:
    """Rows of dicts as a CSV (columns: the given ones, else the union in first-seen order)."""
    cols: List[str] = list(columns or [])
    if not cols:
        for r in rows:
            cols += [k for k in r if k not in cols]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    with atomic_path(path) as tmp:
        tmp.write_text(buf.getvalue())
    return Path(path)


def tensorboard_available() -> bool:
    try:
        import tensorboardX  # noqa: F401
    except ImportError:
        return False
    return True


def write_scalars_tensorboard(logdir, series: Dict[str, Sequence[float]]) -> bool:
    """Write each named series as scalars (step = index) under ``logdir``; False without tensorboardX."""
    if not tensorboard_available():
        return False
    from tensorboardX import SummaryWriter

    with SummaryWriter(str(logdir)) as w:
        for tag, values in series.items():
            for step, v in enumerate(values):
                w.add_scalar(tag, float(v), step)
    return True


def write_losses(run_dir, name: str, history: Sequence[Dict[str, float]]) -> Dict[str, str]:
    """A training history (one dict of loss terms per step) as NAME_losses.csv and TensorBoard."""
    run_dir = Path(run_dir)
    rows = [{"step": k, **h} for k, h in enumerate(history)]
    files = {f"{name}_losses": str(write_csv(run_dir / f"{name}_losses.csv", rows))}
    keys = sorted({k for h in history for k in h})
    if write_scalars_tensorboard(run_dir / "tensorboard" / name, {f"{name}/{k}": [h.get(k, float("nan")) for h in history]
                                                                  for k in keys}):
        files[f"{name}_tensorboard"] = str(run_dir / "tensorboard" / name)
    return files
