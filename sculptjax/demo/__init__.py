"""The built-in demo scene: a rigged, textured creature and a procedural background."""

from sculptjax.demo.asset import (DEMO_JOINTS, DemoAsset, build_demo_asset, demo_background,
                                  demo_texture, reference_camera)

__all__ = ["DEMO_JOINTS", "DemoAsset", "build_demo_asset", "demo_background", "demo_texture",
           "reference_camera"]
