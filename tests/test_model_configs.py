"""The official model configs shipped as package data build the published architectures: the
parameter counts of the networks made from them (abstract parameters, nothing allocated) match the
counts published for the released weights."""

import pytest

from sculptjax.errors import ConfigError
from sculptjax.model_configs import OFFICIAL_CONFIGS, official_config
from sculptjax.pipeline.memory_plan import tree_nbytes
from sculptjax.precision import Precision

FP32 = Precision("fp32")

# published parameter counts of the released checkpoints (model cards, diffusers' and transformers' own counts)
PUBLISHED = {
    "sdxl-base/unet": 2.567e9,
    "sdxl-refiner/unet": 2.260e9,
    "controlnet-depth": 1.251e9,
    "zero123/unet": 0.8595e9,
    "sdxl-base/vae": 83.65e6,
    "sdxl-base/text_encoder": 123.06e6,
    "sdxl-base/text_encoder_2": 694.66e6,
}


def _count(name):
    from sculptjax.pipeline.plan_enhance import (abstract_controlnet, abstract_text_encoder, abstract_unet,
                                                 abstract_vae)

    build = {"unet": abstract_unet, "vae": abstract_vae, "text_encoder": abstract_text_encoder,
             "text_encoder_2": abstract_text_encoder, "controlnet-depth": abstract_controlnet}
    _, params = build[name.split("/")[-1]](official_config(name), FP32)
    return tree_nbytes(params) // 4  # float32 leaves


@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_official_configs_build_the_published_parameter_counts(name):
    assert _count(name) == pytest.approx(PUBLISHED[name], rel=2e-3)


def test_every_official_config_is_shipped_and_an_unknown_name_is_refused():
    for name in OFFICIAL_CONFIGS:
        cfg = official_config(name)
        assert isinstance(cfg, dict) and cfg
    assert official_config("sdxl-base/unet")["cross_attention_dim"] == 2048
    with pytest.raises(ConfigError, match="sdxl-base/unet"):
        official_config("sdxl-base/unett")
