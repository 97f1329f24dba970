"""Reading an evaluation manifest: which (input, coarse, enhanced, category, method) rows to score.

Formats, chosen by the file's suffix:

* ``.csv``: a header row with at least ``input,coarse,enhanced``; optional ``category``, ``method``;
* ``.json``: a list of objects with those keys, or ``{"examples": [...]}``;
* ``.yaml`` / ``.yml``: the same structure as JSON.

Relative image paths are taken relative to the manifest's folder. Every referenced file must
exist (checked here, before any network is loaded).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import List

from sculptjax.errors import InputError
from sculptjax.metrics.evaluate import Example

__all__ = ["load_manifest"]

_KEYS = ("input", "coarse", "enhanced", "category", "method")


def _records(path: Path) -> list:
    suffix = path.suffix.lower()
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read manifest {path}: {e}") from None
    if suffix == ".csv":
        reader = csv.DictReader(text.splitlines())
        if reader.fieldnames is None:
            raise InputError(f"manifest {path} is empty")
        return [dict(r) for r in reader]
    if suffix == ".json":
        try:
            data = json.loads(text)
        except ValueError as e:
            raise InputError(f"manifest {path} is not valid JSON: {e}") from None
    elif suffix in (".yaml", ".yml"):
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise InputError(f"manifest {path} is not valid YAML: {e}") from None
    else:
        raise InputError(f"manifest {path}: unknown format {suffix!r} (use .csv, .json or .yaml)")
    if isinstance(data, dict) and "examples" in data:
        data = data["examples"]
    if not isinstance(data, list) or not all(isinstance(r, dict) for r in data):
        raise InputError(f"manifest {path} must hold a list of objects with keys input, coarse, enhanced")
    return data


def load_manifest(path) -> List[Example]:
    """Manifest file -> list of :class:`Example` with absolute image paths (all checked to exist)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"manifest {path} does not exist")
    recs = _records(path)
    if not recs:
        raise InputError(f"manifest {path} lists no examples")
    out = []
    for i, r in enumerate(recs, start=1):
        r = {str(k).strip().lower(): (v.strip() if isinstance(v, str) else v) for k, v in r.items() if k is not None}
        missing = [k for k in ("input", "coarse", "enhanced") if not r.get(k)]
        if missing:
            raise InputError(f"manifest {path}, row {i}: missing {', '.join(missing)}")
        extra = sorted(set(r) - set(_KEYS))
        if extra:
            raise InputError(f"manifest {path}, row {i}: unknown column(s) {', '.join(extra)} "
                             f"(known: {', '.join(_KEYS)})")
        files = {}
        for k in ("input", "coarse", "enhanced"):
            p = Path(str(r[k])).expanduser()
            p = p if p.is_absolute() else path.parent / p
            if not p.is_file():
                raise InputError(f"manifest {path}, row {i}: {k} image {p} does not exist")
            files[k] = str(p)
        out.append(Example(category=str(r.get("category") or "uncategorized"),
                           method=str(r.get("method") or "ours"), **files))
    return out
