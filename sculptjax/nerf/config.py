"""Config schemas of ``sculptjax reconstruct`` (loaded with ``sculptjax.config.load_config``).

``ReconstructConfig`` holds the guided (Zero-1-to-3 SDS) run; its defaults are the official Image
Sculpting run (configs/zero123.yaml of the official code, threestudio's zero123 system) and are
spelled out again in ``configs/reconstruct/zero123.yaml``. ``PhotometricConfig`` holds the
multi-view mode without guidance (``configs/reconstruct/photometric.yaml``).

The schemas are plain (mutable) dataclasses of YAML-friendly types; ``*.field_config()`` etc.
turn them into the frozen, hashable configs the jit-compiled code takes as static arguments.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass
from dataclasses import field as dc_field
from typing import List

from sculptjax.errors import ConfigError
from sculptjax.nerf.field import FieldConfig
from sculptjax.nerf.hash_encoding import HashEncodingConfig
from sculptjax.nerf.losses import LossWeights
from sculptjax.nerf.sds import SDSConfig
from sculptjax.nerf.volume_render import RenderConfig

__all__ = ["FieldSchema", "OptimSchema", "ReferenceViewSchema", "RandomViewSchema", "GuidanceSchema",
           "LossSchema", "ReconstructConfig", "PhotometricConfig"]


def _schema_fields(cls, names=None):
    """(name, type, field) of ``cls``'s dataclass fields (those in ``names``), with its defaults."""
    hints = typing.get_type_hints(cls)
    return [(f.name, hints[f.name], dc_field(default=f.default)) for f in dataclasses.fields(cls)
            if names is None or f.name in names]


def _schema(name: str, fields, doc: str, **methods):
    """A plain (mutable) dataclass schema for OmegaConf, defined in this module."""
    cls = dataclasses.make_dataclass(name, fields, namespace=dict(methods, __doc__=doc))
    cls.__module__ = __name__
    return cls


# the hash-encoding settings a reconstruct YAML exposes (flattened into ``field``)
_ENCODING_KEYS = ("n_levels", "n_features_per_level", "log2_hashmap_size", "base_resolution", "per_level_scale")


def _field_config(self) -> FieldConfig:
    enc = HashEncodingConfig(**{k: getattr(self, k) for k in _ENCODING_KEYS})
    return FieldConfig(encoding=enc, **{f.name: getattr(self, f.name) for f in dataclasses.fields(FieldConfig)
                                        if f.name != "encoding"})


FieldSchema = _schema(
    "FieldSchema",
    [fl for f in _schema_fields(FieldConfig) for fl in
     (_schema_fields(HashEncodingConfig, _ENCODING_KEYS) if f[0] == "encoding" else [f])],
    "``FieldConfig`` with its hash encoding flattened; the defaults are FieldConfig's.",
    field_config=_field_config)


@dataclass
class OptimSchema:
    lr: float = 0.01
    beta1: float = 0.9
    beta2: float = 0.99
    eps: float = 1e-15


@dataclass
class ReferenceViewSchema:
    elevation: float = 0.0
    azimuth: float = 0.0
    distance: float = 3.8
    fovy: float = 20.0
    resolutions: List[int] = dc_field(default_factory=lambda: [128, 256, 512])
    milestones: List[int] = dc_field(default_factory=lambda: [400, 800])


@dataclass
class RandomViewSchema:
    resolutions: List[int] = dc_field(default_factory=lambda: [64, 128, 256])
    batch_sizes: List[int] = dc_field(default_factory=lambda: [4, 2, 1])
    milestones: List[int] = dc_field(default_factory=lambda: [400, 800])
    elevation_range: List[float] = dc_field(default_factory=lambda: [-10.0, 80.0])
    azimuth_range: List[float] = dc_field(default_factory=lambda: [-180.0, 180.0])
    distance_range: List[float] = dc_field(default_factory=lambda: [3.8, 3.8])
    fovy_range: List[float] = dc_field(default_factory=lambda: [20.0, 20.0])


@dataclass
class GuidanceSchema:
    model: str = "bennyguo/zero123-xl-diffusers"   # diffusers-format folder or local HF cache id
    guidance_scale: float = 3.0
    min_step_percent: List[float] = dc_field(default_factory=lambda: [0.4, 0.2])   # [start, end]
    max_step_percent: List[float] = dc_field(default_factory=lambda: [0.85, 0.5])
    anneal_steps: List[int] = dc_field(default_factory=lambda: [0, 200])
    resolution: int = 256

    def sds_config(self) -> SDSConfig:
        return SDSConfig(1000, self.min_step_percent[0], self.max_step_percent[0],
                         self.min_step_percent[1], self.max_step_percent[1],
                         self.anneal_steps[0], self.anneal_steps[1], self.resolution)


LossSchema = _schema("LossSchema", _schema_fields(LossWeights),
                     "The loss lambdas of ``LossWeights``, with its defaults.",
                     weights=lambda self: LossWeights(**vars(self)))


@dataclass
class ReconstructConfig:
    """The guided single-view run (defaults: the official zero123 run)."""

    seed: int = 0
    steps: int = 1000
    num_samples: int = 512
    num_importance: int = 0
    background: List[float] = dc_field(default_factory=lambda: [1.0, 1.0, 1.0])
    # rays per rematerialised chunk of a training step (its memory is one chunk's graph: ~8.5 MiB
    # per ray at 512 samples, so 2048 rays ~17 GiB) and per chunk of evaluation renders
    chunk: int = 2048
    checkpoint_every: int = 100
    field: FieldSchema = dc_field(default_factory=FieldSchema)
    optim: OptimSchema = dc_field(default_factory=OptimSchema)
    reference: ReferenceViewSchema = dc_field(default_factory=ReferenceViewSchema)
    random_views: RandomViewSchema = dc_field(default_factory=RandomViewSchema)
    guidance: GuidanceSchema = dc_field(default_factory=GuidanceSchema)
    loss: LossSchema = dc_field(default_factory=LossSchema)

    def render_config(self, randomized: bool = True) -> RenderConfig:
        return RenderConfig(self.num_samples, self.num_importance, randomized, normals=True, chunk=self.chunk)

    def validate(self) -> "ReconstructConfig":
        r, v = self.reference, self.random_views
        if len(r.resolutions) != len(r.milestones) + 1:
            raise ConfigError("reference.resolutions needs one more entry than reference.milestones")
        if not (len(v.resolutions) == len(v.batch_sizes) == len(v.milestones) + 1):
            raise ConfigError("random_views.resolutions and batch_sizes need one more entry than milestones")
        if len(self.background) != 3:
            raise ConfigError(f"background must be 3 floats, got {self.background}")
        if r.distance <= self.field.radius * 3 ** 0.5:
            raise ConfigError(f"reference.distance {r.distance} puts the camera inside the bound "
                              f"(cube of half-size field.radius={self.field.radius}); move it out")
        if v.distance_range[0] <= self.field.radius * 3 ** 0.5:
            raise ConfigError(f"random_views.distance_range {v.distance_range} reaches inside the bound "
                              f"(cube of half-size field.radius={self.field.radius})")
        self.field.field_config()
        self.guidance.sds_config()
        return self


@dataclass
class PhotometricConfig:
    """Multi-view photometric reconstruction (no guidance) of posed RGBA views."""

    seed: int = 0
    steps: int = 700
    rays_per_step: int = 2048
    num_samples: int = 40
    num_importance: int = 0
    scan_chunk: int = 50                 # steps per jit-compiled lax.scan block
    occupancy_resolution: int = 64       # 0: no occupancy grid
    occupancy_every: int = 50
    occupancy_threshold: float = 0.01
    background: List[float] = dc_field(default_factory=lambda: [1.0, 1.0, 1.0])
    mask_weight: float = 1.0
    lr_end_factor: float = 0.1           # exponential decay of lr to this fraction at the last step
    field: FieldSchema = dc_field(default_factory=lambda: FieldSchema(
        radius=1.0, n_levels=8, log2_hashmap_size=16, base_resolution=16, per_level_scale=1.5,
        blob_scale=5.0, blob_std=0.5))
    optim: OptimSchema = dc_field(default_factory=OptimSchema)

    def render_config(self, randomized: bool = True, chunk: int = 4096) -> RenderConfig:
        return RenderConfig(self.num_samples, self.num_importance, randomized, normals=False, chunk=chunk)

    def validate(self) -> "PhotometricConfig":
        if self.steps < 1 or self.rays_per_step < 1 or self.scan_chunk < 1:
            raise ConfigError("photometric: steps, rays_per_step and scan_chunk must be >= 1")
        if len(self.background) != 3:
            raise ConfigError(f"background must be 3 floats, got {self.background}")
        self.field.field_config()
        return self
