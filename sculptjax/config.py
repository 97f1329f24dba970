"""Typed configs: dataclass schemas, YAML files in ``configs/``, ``key=value`` overrides.

Precedence: schema defaults < YAML file(s) < command-line overrides. Unknown keys, wrong types
and malformed overrides raise ConfigError naming the key (OmegaConf structured configs do the
type checking). ``load_config`` returns a plain dataclass instance.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
from pathlib import Path
from typing import Any, Iterable, Type, TypeVar

import yaml
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from sculptjax.errors import ConfigError

__all__ = ["load_config", "config_to_dict", "config_to_yaml", "parse_overrides", "config_hash",
           "packaged_config_dir"]

T = TypeVar("T")


def parse_overrides(overrides: Iterable[str]) -> list[str]:
    """Check that each override looks like ``dotted.key=value``; return them as a list."""
    out = []
    for o in overrides:
        if "=" not in o or o.startswith("="):
            raise ConfigError(f"override {o!r} must look like key=value (e.g. enhance.tau_f=0.3)")
        out.append(o)
    return out


def _read_yaml(path: Path) -> dict:
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ConfigError(f"{path} is not valid YAML: {e}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path} must hold a mapping of keys at the top level, got {type(data).__name__}")
    return data


def _explain(e: OmegaConfBaseException, origin: str) -> ConfigError:
    key = getattr(e, "full_key", None) or getattr(e, "key", None)
    msg = str(e).split("\n")[0]
    where = f" (key {key!r})" if key else ""
    return ConfigError(f"{origin}{where}: {msg}")


def load_config(schema: Type[T], yaml_path=None, overrides: Iterable[str] = (), *,
                extra: dict | None = None) -> T:
    """Merge schema defaults, an optional YAML file, a dict and ``key=value`` overrides.

    Returns an instance of ``schema`` (a dataclass). Raises ConfigError on an unknown key or a
    value of the wrong type, naming the key and where it came from.
    """
    if not dataclasses.is_dataclass(schema):
        raise TypeError(f"{schema} is not a dataclass schema")
    base = OmegaConf.structured(schema)
    layers = []
    if yaml_path is not None:
        layers.append((str(yaml_path), _read_yaml(Path(yaml_path))))
    if extra:
        layers.append(("config", extra))
    cfg = base
    for origin, data in layers:
        try:
            cfg = OmegaConf.merge(cfg, data)
        except OmegaConfBaseException as e:
            raise _explain(e, origin) from None
    ov = parse_overrides(overrides)
    if ov:
        try:
            cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(ov))
        except OmegaConfBaseException as e:
            raise _explain(e, "command-line override") from None
    try:
        obj = OmegaConf.to_object(cfg)
    except OmegaConfBaseException as e:
        raise _explain(e, "config") from None
    _check_finite(obj, "")
    return obj


def _check_finite(obj: Any, prefix: str) -> None:
    """ConfigError naming the first float field (at any depth) that is NaN or inf."""
    import math

    if dataclasses.is_dataclass(obj):
        items = [(f.name, getattr(obj, f.name)) for f in dataclasses.fields(obj)]
    elif isinstance(obj, dict):
        items = list(obj.items())
    elif isinstance(obj, (list, tuple)):
        items = list(enumerate(obj))
    else:
        return
    for k, v in items:
        key = f"{prefix}{k}" if isinstance(k, str) else f"{prefix.rstrip('.')}[{k}]"
        if isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(f"config key {key!r} must be a finite number, got {v}")
        _check_finite(v, f"{key}.")


def config_to_dict(cfg: Any) -> dict:
    """A (nested) dataclass config as plain Python containers."""
    return OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True)


def config_to_yaml(cfg: Any) -> str:
    return yaml.safe_dump(config_to_dict(cfg), sort_keys=False)


def config_hash(*parts: Any) -> str:
    """A stable content hash (hex, 16 chars) of configs and plain values, for stage caching."""
    import hashlib
    import json

    def norm(x):
        if dataclasses.is_dataclass(x):
            return config_to_dict(x)
        return x

    blob = json.dumps([norm(p) for p in parts], sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def packaged_config_dir(name: str) -> Path:
    """The folder ``configs/<name>`` shipped with the package (e.g. ``"edits"``: the edit specs the
    demo and the built-in cases read), found through ``importlib.resources`` so that it works
    from a checkout and from an installed wheel alike."""
    d = importlib.resources.files("sculptjax").joinpath("configs", name)
    if not d.is_dir():
        raise ConfigError(f"the package data folder configs/{name} is missing from {d}; reinstall sculptjax "
                          "(its wheel ships configs/) or run from a checkout")
    return Path(str(d))

