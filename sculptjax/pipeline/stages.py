"""Content-hashed pipeline stages: a stage re-runs only when the hash of its inputs changes.

Each stage writes into ``RUN/<stage>/`` and leaves ``RUN/<stage>/stage.json`` with the hash of
its inputs and config, the files it wrote and how long it took. ``RUN/stages.log`` gets one line
per stage and run: ``ran <stage> <hash>`` or ``cached <stage> <hash>``. A stage that fails leaves
no stage.json, so the next run redoes it.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict

from sculptjax.config import config_hash
from sculptjax.io.atomic import atomic_path

__all__ = ["StageResult", "run_stage", "file_digest", "read_stage_log"]


@dataclass(frozen=True)
class StageResult:
    """What a stage produced: its output files (name -> path), a summary dict, and whether it ran."""

    name: str
    digest: str
    files: Dict[str, str]
    summary: Dict[str, Any]
    ran: bool


def file_digest(path) -> str:
    """SHA-256 (hex, 16 chars) of a file's bytes; the digest of a missing path is 'missing'."""
    p = Path(path)
    if not p.is_file():
        return "missing"
    h = hashlib.sha256()
    with open(p, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def _log(run_dir: Path, line: str) -> None:
    with open(run_dir / "stages.log", "a") as fh:
        fh.write(line + "\n")


def read_stage_log(run_dir) -> list[str]:
    p = Path(run_dir) / "stages.log"
    return p.read_text().splitlines() if p.is_file() else []


def run_stage(run_dir, name: str, inputs: Dict[str, Any],
              fn: Callable[[Path], tuple[Dict[str, str], Dict[str, Any]]]) -> StageResult:
    """Run ``fn(stage_dir) -> (files, summary)`` unless ``RUN/name/stage.json`` has the same hash.

    ``inputs`` holds everything the stage depends on: configs (dataclasses), plain values, and
    digests of upstream files (use ``file_digest`` or the upstream StageResult.digest).
    """
    run_dir = Path(run_dir)
    stage_dir = run_dir / name
    digest = config_hash(name, inputs)
    record = stage_dir / "stage.json"
    if record.is_file():
        try:
            prev = json.loads(record.read_text())
        except ValueError:
            prev = {}
        if prev.get("digest") == digest and all(Path(p).exists() for p in prev.get("files", {}).values()):
            _log(run_dir, f"cached {name} {digest}")
            return StageResult(name, digest, prev["files"], prev.get("summary", {}), ran=False)
        record.unlink()
    stage_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    files, summary = fn(stage_dir)
    files = {k: str(v) for k, v in (files or {}).items()}
    out = {"digest": digest, "files": files, "summary": summary or {},
           "seconds": round(time.perf_counter() - t0, 3)}
    with atomic_path(record) as tmp:
        tmp.write_text(json.dumps(out, indent=1, default=str))
    method = out["summary"].get("method")  # stages with alternatives (mask, inpaint) say which ran
    _log(run_dir, f"ran {name} {digest}" + (f" method={method}" if method else ""))
    return StageResult(name, digest, files, out["summary"], ran=True)
