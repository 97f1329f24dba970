"""The state a demo stage receives: the output folder, the asset, and a record of written files."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict

from sculptjax.demo.asset import DemoAsset

__all__ = ["DemoContext"]


@dataclass
class DemoContext:
    """Passed to each ``sculptjax/demo/stage_*.py``'s ``run(ctx)``.

    Attributes:
        out: the demo's output folder (exists).
        asset: the demo creature (mesh, skeleton, background).
        size: the image size of renders (square).
        seed: the seed every stage derives its PRNG keys from.
        quick: if True, stages use their smallest settings (used by the tests).
        files: name -> path of everything written so far (the manifest).
        notes: name -> short text a stage wants printed at the end.
    """

    out: Path
    asset: DemoAsset
    size: int = 512
    seed: int = 0
    quick: bool = False
    files: Dict[str, str] = field(default_factory=dict)
    notes: Dict[str, str] = field(default_factory=dict)

    def path(self, *parts: str) -> Path:
        p = self.out.joinpath(*parts)
        p.parent.mkdir(parents=True, exist_ok=True)
        return p
