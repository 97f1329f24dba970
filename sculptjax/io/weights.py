"""Weight files: safetensors (read without pickles), and the local Hugging Face cache.

``load_safetensors`` parses the safetensors header itself so that bfloat16 tensors load as
``ml_dtypes.bfloat16`` numpy arrays. Pickled checkpoints (.bin/.ckpt/.pt/.pth) are refused unless
``allow_pickle=True``; then torch reads them with ``weights_only=True``.
"""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path
from typing import Dict

import ml_dtypes
import numpy as np

from sculptjax.errors import MissingWeightsError, WeightsError

__all__ = ["load_safetensors", "save_safetensors", "load_weights", "resolve_model_dir"]

_DTYPES = {
    "F64": np.float64, "F32": np.float32, "F16": np.float16, "BF16": ml_dtypes.bfloat16,
    "I64": np.int64, "I32": np.int32, "I16": np.int16, "I8": np.int8, "U8": np.uint8, "BOOL": np.bool_,
}
_PICKLE_SUFFIXES = (".bin", ".ckpt", ".pt", ".pth", ".pkl")


def load_safetensors(path) -> Dict[str, np.ndarray]:
    """Read every tensor of a .safetensors file into a dict of numpy arrays (names as stored)."""
    path = Path(path)
    if path.suffix in _PICKLE_SUFFIXES:
        raise WeightsError(f"{path} is a pickle checkpoint; use load_weights(..., allow_pickle=True) "
                           "if you trust it, or convert it to safetensors")
    if not path.is_file():
        raise MissingWeightsError(f"weight file {path} does not exist")
    with open(path, "rb") as fh:
        head = fh.read(8)
        if len(head) != 8:
            raise WeightsError(f"{path} is too short to be a safetensors file")
        (n,) = struct.unpack("<Q", head)
        if n > os.path.getsize(path):
            raise WeightsError(f"{path} has a corrupt safetensors header (length {n})")
        try:
            header = json.loads(fh.read(n))
        except ValueError:
            raise WeightsError(f"{path} has a safetensors header that is not JSON") from None
        data = fh.read()
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        dt = _DTYPES.get(info["dtype"])
        if dt is None:
            raise WeightsError(f"{path}: tensor {name!r} has unsupported dtype {info['dtype']}")
        a, b = info["data_offsets"]
        arr = np.frombuffer(data[a:b], dtype=dt).reshape(info["shape"])
        out[name] = arr.copy()
    return out


def save_safetensors(path, tensors: Dict[str, np.ndarray], metadata: Dict[str, str] | None = None) -> None:
    """Write a dict of arrays as safetensors, atomically."""
    from safetensors.numpy import save_file

    from sculptjax.io.atomic import atomic_path

    arrays = {k: np.ascontiguousarray(np.asarray(v)) for k, v in tensors.items()}
    with atomic_path(path) as tmp:
        save_file(arrays, str(tmp), metadata=metadata)


def load_weights(path, allow_pickle: bool = False) -> Dict[str, np.ndarray]:
    """Load safetensors, or (only with ``allow_pickle=True``) a torch pickle checkpoint."""
    path = Path(path)
    if path.suffix in _PICKLE_SUFFIXES:
        if not allow_pickle:
            raise WeightsError(f"refusing to unpickle {path}: pickles can run code. Pass "
                               "allow_pickle=True if you trust the file, or convert it to safetensors")
        if not path.is_file():
            raise MissingWeightsError(f"weight file {path} does not exist")
        import torch

        sd = torch.load(path, map_location="cpu", weights_only=True)
        sd = sd.get("state_dict", sd)
        return {k: v.float().numpy() if v.dtype == torch.bfloat16 else v.numpy() for k, v in sd.items()}
    return load_safetensors(path)


def resolve_model_dir(path_or_repo_id: str, subfolder: str | None = None) -> Path:
    """A local folder for a model: the path itself, or a repo id in the local HF cache (offline).

    Raises MissingWeightsError that shows where the folder was looked for.
    """
    p = Path(path_or_repo_id).expanduser()
    if p.exists():
        out = p / subfolder if subfolder else p
        if not out.is_dir():
            raise MissingWeightsError(f"{p} has no subfolder {subfolder!r}")
        return out
    if "/" in str(path_or_repo_id) and not str(path_or_repo_id).startswith((".", "/")):
        cache = Path(os.environ.get("HF_HUB_CACHE") or Path(os.environ.get("HF_HOME", "~/.cache/huggingface")).expanduser() / "hub")
        repo = cache.expanduser() / ("models--" + str(path_or_repo_id).replace("/", "--"))
        snaps = repo / "snapshots"
        if snaps.is_dir():
            ref = repo / "refs" / "main"
            cands = [snaps / ref.read_text().strip()] if ref.is_file() else sorted(snaps.iterdir())
            for c in cands:
                out = c / subfolder if subfolder else c
                if out.is_dir():
                    return out
        raise MissingWeightsError(
            f"model {path_or_repo_id!r} is not on this machine: no folder of that name and nothing at "
            f"{repo}. sculptjax never downloads weights; put a diffusers/transformers folder there "
            f"(e.g. `huggingface-cli download {path_or_repo_id}` on a machine with network) or pass its path")
    raise MissingWeightsError(f"model folder {p} does not exist")
