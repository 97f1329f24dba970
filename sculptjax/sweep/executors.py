"""Executors: ``local`` (one run after another in this process) and ``ray`` (one Ray task each).

Both call the same ``execute_batch`` on batches of runs (a traced-knob group, or one run) with
plain-data arguments, so a run gives the same files whichever executor ran it. Ray is optional (``pip install 'sculptjax[ray]'``).
"""

from __future__ import annotations

from typing import Callable, Dict, List

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from sculptjax.errors import ConfigError

__all__ = ["LocalExecutor", "RayExecutor", "make_executor"]


def _progress(console):
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), console=console, transient=False)


def _describe(results: List[dict]) -> str:
    return ", ".join(f"{r['run_id']}: {r['status']}" for r in results)


class LocalExecutor:
    """Runs each batch in turn in this process."""

    def map(self, fn: Callable, batches: List[List[dict]], *args, console=None) -> List[dict]:
        """``fn(batch, *args) -> results`` for each batch; every result, in order."""
        out = []
        with _progress(console) as prog:
            task = prog.add_task("runs", total=sum(len(b) for b in batches))
            for b in batches:
                res = fn(b, *args)
                out.extend(res)
                prog.update(task, advance=len(b), description=_describe(res))
        return out


class RayExecutor:
    """Submits each batch of runs as a Ray task with its declared CPU/GPU needs.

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

    def map(self, fn: Callable, batches: List[List[dict]], *args, console=None) -> List[dict]:
        """One Ray task per batch; every result, in order of completion."""
        remote = self.ray.remote(**self.options)(fn)
        pending = {remote.remote(b, *args): b for b in batches}
        out = []
        with _progress(console) as prog:
            task = prog.add_task("ray runs", total=sum(len(b) for b in batches))
            while pending:
                done, _ = self.ray.wait(list(pending), num_returns=1)
                for ref in done:
                    b = pending.pop(ref)
                    res = self.ray.get(ref)
                    out.extend(res)
                    prog.update(task, advance=len(b), description=_describe(res))
        return out


def make_executor(kind: str, *, address: str | None = None, resources=None):
    if kind == "local":
        return LocalExecutor()
    if kind == "ray":
        return RayExecutor(address=address, resources=resources)
    raise ConfigError(f"unknown executor {kind!r}; use 'local' or 'ray'")
