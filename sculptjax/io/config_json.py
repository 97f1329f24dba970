"""The one reader of model config files (``config.json``, ``scheduler_config.json``).

``read_config_json`` returns the top-level JSON object of a file; ``check_config_types`` checks the
types of the fields a loader reads. Errors are typed: a missing file is a MissingWeightsError (the
model folder is incomplete), a file that is no JSON object, or a field of the wrong type, is a
ConfigError naming the file and the key.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict, Mapping

from sculptjax.errors import ConfigError, MissingWeightsError

__all__ = ["read_config_json", "check_config_types", "config_kind_matches"]


def read_config_json(path, what: str = "model config") -> Dict[str, Any]:
    """The JSON object stored in ``path`` (a file, or a folder holding ``config.json``)."""
    p = Path(path)
    if p.is_dir():
        p = p / "config.json"
    if not p.is_file():
        raise MissingWeightsError(f"{what} {p} does not exist: the model folder needs it")
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"cannot read {what} {p}: {getattr(e, 'strerror', None) or e}") from None
    except ValueError as e:
        raise ConfigError(f"{what} {p} is not valid JSON: {e}") from None
    if not isinstance(d, dict):
        raise ConfigError(f"{what} {p} must hold a JSON object {{...}} at the top level, "
                          f"got a {type(d).__name__}")
    return d


def _is(kind: str, v) -> bool:
    num = isinstance(v, (int, float)) and not isinstance(v, bool)
    integer = isinstance(v, int) and not isinstance(v, bool)
    if kind == "null":
        return v is None
    if kind == "int":
        return integer
    if kind == "num":
        return num
    if kind == "bool":
        return isinstance(v, bool)
    if kind == "str":
        return isinstance(v, str)
    if kind == "intss":
        return isinstance(v, (list, tuple)) and all(_is("int", x) or _is("ints", x) for x in v)
    if kind.endswith("s") and kind[:-1] in ("int", "num", "bool", "str"):
        return isinstance(v, (list, tuple)) and all(_is(kind[:-1], x) for x in v)
    raise ValueError(f"unknown config kind {kind!r}")


def config_kind_matches(kind: str, value) -> bool:
    """Whether ``value`` is of ``kind``: alternatives split by ``|`` among int, num, bool, str,
    null and their lists ints, nums, bools, strs (and intss, a list of ints or of int lists)."""
    return any(_is(k, value) for k in kind.split("|"))


def check_config_types(d: Mapping[str, Any], kinds: Mapping[str, str], source: str) -> None:
    """ConfigError for the first key of ``d`` listed in ``kinds`` whose value is not of its kind."""
    for key, kind in kinds.items():
        if key in d and not config_kind_matches(kind, d[key]):
            want = " or ".join(kind.split("|"))
            raise ConfigError(f"{source}: key {key!r} should be {want}, got {d[key]!r}"[:400])
