"""Executors: ``local`` (one run after another in this process) and ``ray`` (one Ray task each).

Both call the same ``execute_run`` with plain-data arguments, so a run gives the same files
whichever executor ran it. Ray is optional (``pip install 'sculptjax[ray]'``).
"""

from __future__ import annotations

from typing import Callable, Dict, List

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from sculptjax.errors import ConfigError

__all__ = ["LocalExecutor", "RayExecutor", "make_executor"]


def _progress(console):
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), console=console, transient=False)


class LocalExecutor:
    """Runs each run in turn in this process."""

    def map(self, fn: Callable, runs: List[dict], *args, console=None) -> List[dict]:
        out = []
        with _progress(console) as prog:
            task = prog.add_task("runs", total=len(runs))
            for r in runs:
                res = fn(r, *args)
                out.append(res)
                prog.update(task, advance=1, description=f"{r['run_id']}: {res['status']}")
        return out


class RayExecutor:
    """Submits each run as a Ray task with its declared CPU/GPU needs.

    ``address`` joins an existing cluster (``ray.init(address=...)``); without it a local Ray is
    started (or the one already running in this process is used). Results land in the shared run
    root, which every node must see.
    """

    def __init__(self, address: str | None = None, resources: Dict[str, float] | None = None):
        try:
            import ray
        except ImportError:
            raise ConfigError("the ray executor needs Ray: pip install 'sculptjax[ray]'") from None
        self.ray = ray
        if not ray.is_initialized():
            ray.init(address=address, ignore_reinit_error=True, include_dashboard=False,
                     log_to_driver=False)
        res = resources or {}
        self.options = {"num_cpus": float(res.get("num_cpus", 1)), "num_gpus": float(res.get("num_gpus", 0))}

    def map(self, fn: Callable, runs: List[dict], *args, console=None) -> List[dict]:
        remote = self.ray.remote(**self.options)(fn)
        pending = {remote.remote(r, *args): r for r in runs}
        out = []
        with _progress(console) as prog:
            task = prog.add_task("ray runs", total=len(runs))
            while pending:
                done, _ = self.ray.wait(list(pending), num_returns=1)
                for ref in done:
                    r = pending.pop(ref)
                    res = self.ray.get(ref)
                    out.append(res)
                    prog.update(task, advance=1, description=f"{r['run_id']}: {res['status']}")
        return out


def make_executor(kind: str, *, address: str | None = None, resources=None):
    if kind == "local":
        return LocalExecutor()
    if kind == "ray":
        return RayExecutor(address=address, resources=resources)
    raise ConfigError(f"unknown executor {kind!r}; use 'local' or 'ray'")
