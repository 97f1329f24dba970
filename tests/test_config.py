from dataclasses import dataclass, field
from typing import List

import pytest

from sculptjax.config import config_hash, config_to_dict, load_config
from sculptjax.errors import ConfigError


@dataclass
class Inner:
    tau_f: float = 0.2
    layers: List[str] = field(default_factory=lambda: ["up_blocks.0"])


@dataclass
class Schema:
    steps: int = 100
    name: str = "run"
    inner: Inner = field(default_factory=Inner)


def test_precedence(tmp_path):
    y = tmp_path / "c.yaml"
    y.write_text("steps: 50\ninner:\n  tau_f: 0.5\n")
    cfg = load_config(Schema, y, ["inner.tau_f=0.3"])
    assert isinstance(cfg, Schema) and isinstance(cfg.inner, Inner)
    assert cfg.steps == 50 and cfg.inner.tau_f == 0.3 and cfg.name == "run"


@pytest.mark.parametrize("yaml_text,overrides,match", [
    ("stepz: 3\n", [], "stepz"),
    ("", ["inner.tau_g=1"], "tau_g"),
    ("steps: many\n", [], "steps"),
    ("", ["steps"], "key=value"),
    ("- a\n- b\n", [], "mapping"),
])
def test_errors_name_the_key(tmp_path, yaml_text, overrides, match):
    y = tmp_path / "c.yaml"
    y.write_text(yaml_text)
    with pytest.raises(ConfigError, match=match):
        load_config(Schema, y, overrides)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(Schema, tmp_path / "nope.yaml")


def test_hash_is_stable_and_sensitive():
    a, b = Schema(), Schema()
    assert config_hash(a) == config_hash(b)
    b.inner.tau_f = 0.21
    assert config_hash(a) != config_hash(b)
    assert config_to_dict(a)["inner"]["layers"] == ["up_blocks.0"]


def test_packaged_config_dir_holds_the_edit_specs_and_names_a_missing_folder():
    from sculptjax.config import packaged_config_dir

    d = packaged_config_dir("edits")
    assert {"pose.yaml", "rotation.yaml", "drag.yaml"} <= {p.name for p in d.iterdir()}
    with pytest.raises(ConfigError, match="configs/no_such_folder"):
        packaged_config_dir("no_such_folder")
