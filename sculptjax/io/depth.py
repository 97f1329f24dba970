"""Depth maps as float32 EXR, bit-exact (ZIP compression is lossless; inf and NaN survive).

Depth is camera-space z (positive), 0 where nothing is hit (docs/architecture.md). The channel is "Z".
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict

import numpy as np
import OpenEXR

from sculptjax.errors import InputError
from sculptjax.io.atomic import atomic_path

__all__ = ["save_depth_exr", "load_depth_exr", "read_exr_channels", "write_exr_channels"]


def write_exr_channels(path, channels: Dict[str, np.ndarray]) -> Path:
    """Write float32 (H, W) channels to a ZIP-compressed scanline EXR, atomically."""
    chans = {}
    shape = None
    for name, a in channels.items():
        a = np.ascontiguousarray(np.asarray(a, np.float32))
        if a.ndim != 2 or min(a.shape) < 1:
            raise InputError(f"EXR channel {name!r} must be a non-empty (H, W) array, got {a.shape}")
        if shape is not None and a.shape != shape:
            raise InputError(f"EXR channels differ in shape: {shape} vs {a.shape}")
        shape = a.shape
        chans[name] = a
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    p = Path(path)
    with atomic_path(p) as tmp:
        with OpenEXR.File(header, chans) as f:
            f.write(str(tmp))
    return p


def read_exr_channels(path) -> Dict[str, np.ndarray]:
    """Every channel of an EXR file as (H, W) arrays (copied inside the file's `with` block)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"EXR file {p} does not exist")
    try:
        with OpenEXR.File(str(p), separate_channels=True) as f:
            # channels() is only valid inside the block: copy now.
            return {name: np.array(ch.pixels) for name, ch in f.channels().items()}
    except (RuntimeError, OSError) as e:
        raise InputError(f"cannot read EXR file {p}: {e}") from None


def save_depth_exr(path, depth) -> Path:
    """Write an (H, W) float32 depth map to ``path`` (EXR, channel Z), atomically."""
    d = np.asarray(depth)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.ndim != 2:
        raise InputError(f"depth must be (H, W), got shape {d.shape}")
    return write_exr_channels(path, {"Z": d.astype(np.float32)})


def load_depth_exr(path) -> np.ndarray:
    """Read a depth EXR written by ``save_depth_exr`` (or any single-channel EXR) as (H, W) float32."""
    ch = read_exr_channels(path)
    for name in ("Z", "Y", "R", "depth"):
        if name in ch:
            return ch[name].astype(np.float32)
    if len(ch) == 1:
        return next(iter(ch.values())).astype(np.float32)
    raise InputError(f"depth EXR {path} has channels {sorted(ch)}; expected Z")
