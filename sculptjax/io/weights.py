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
from typing import Dict, List, Optional, Tuple

import ml_dtypes
import numpy as np

from sculptjax.errors import MissingWeightsError, WeightsError

__all__ = ["load_safetensors", "save_safetensors", "load_weights", "resolve_model_dir", "hf_cache_dir",
           "check_finite_weights", "find_safetensors"]

# Set to 1 to load weights that hold NaN or inf (they are refused by default).
ALLOW_NONFINITE_ENV = "SCULPTJAX_ALLOW_NONFINITE_WEIGHTS"

_DTYPES = {
    "F64": np.float64, "F32": np.float32, "F16": np.float16, "BF16": ml_dtypes.bfloat16,
    "I64": np.int64, "I32": np.int32, "I16": np.int16, "I8": np.int8, "U8": np.uint8, "BOOL": np.bool_,
}
_PICKLE_SUFFIXES = (".bin", ".ckpt", ".pt", ".pth", ".pkl")


def load_safetensors(path, allow_nonfinite: bool | None = None) -> Dict[str, np.ndarray]:
    """Read every tensor of a .safetensors file into a dict of numpy arrays (names as stored).

    A header whose offsets run past the end of the file (a truncated download) or disagree with a
    tensor's shape raises WeightsError naming the tensor; so does a float tensor holding NaN or
    inf, unless ``allow_nonfinite`` (default: the ``SCULPTJAX_ALLOW_NONFINITE_WEIGHTS`` variable).
    """
    path = Path(path)
    if path.suffix in _PICKLE_SUFFIXES:
        raise WeightsError(f"{path} is a pickle checkpoint; use load_weights(..., allow_pickle=True) "
                           "if you trust it, or convert it to safetensors")
    if not path.is_file():
        raise MissingWeightsError(f"weight file {path} does not exist")
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
            if len(head) != 8:
                raise WeightsError(f"{path} is too short to be a safetensors file")
            (n,) = struct.unpack("<Q", head)
            if n > os.path.getsize(path) - 8:
                raise WeightsError(f"{path} has a corrupt safetensors header (length {n})")
            try:
                header = json.loads(fh.read(n))
            except ValueError:
                raise WeightsError(f"{path} has a safetensors header that is not JSON") from None
            data = fh.read()
    except OSError as e:
        raise WeightsError(f"cannot read weight file {path}: {e.strerror or e}") from None
    if not isinstance(header, dict):
        raise WeightsError(f"{path} has a safetensors header that is not a JSON object")
    out = {name: _tensor_of(path, name, info, data) for name, info in header.items() if name != "__metadata__"}
    check_finite_weights(out, str(path), allow_nonfinite)
    return out


def _tensor_of(path: Path, name: str, info, data: bytes) -> np.ndarray:
    try:
        dt = _DTYPES.get(info["dtype"])
        shape = [int(d) for d in info["shape"]]
        a, b = (int(x) for x in info["data_offsets"])
    except (KeyError, TypeError, ValueError):
        raise WeightsError(f"{path}: tensor {name!r} has a malformed header entry {info!r}"[:300]) from None
    if dt is None:
        raise WeightsError(f"{path}: tensor {name!r} has unsupported dtype {info['dtype']}")
    if b > len(data):
        raise WeightsError(f"{path} is truncated: tensor {name!r} ends at byte {b} of the data but the file "
                           f"holds {len(data)}; download it again")
    if not 0 <= a <= b or b - a != int(np.prod(shape)) * np.dtype(dt).itemsize:
        raise WeightsError(f"{path}: tensor {name!r} spans bytes {a}..{b}, which does not fit its shape "
                           f"{shape} of {info['dtype']}: the file is corrupt")
    return np.frombuffer(data[a:b], dtype=dt).reshape(shape).copy()


def check_finite_weights(tensors: Dict[str, np.ndarray], where: str, allow_nonfinite: bool | None = None) -> None:
    """WeightsError naming the first float tensor that holds NaN or inf (unless allowed)."""
    if allow_nonfinite is None:
        allow_nonfinite = os.environ.get(ALLOW_NONFINITE_ENV, "") not in ("", "0")
    if allow_nonfinite:
        return
    for name, arr in tensors.items():
        a = np.asarray(arr)
        if a.dtype.kind == "f" or a.dtype == ml_dtypes.bfloat16:
            if not np.isfinite(a).all():
                raise WeightsError(f"{where}: tensor {name!r} holds NaN or inf; the weights are broken. "
                                   f"Set {ALLOW_NONFINITE_ENV}=1 to load them anyway")


def save_safetensors(path, tensors: Dict[str, np.ndarray], metadata: Dict[str, str] | None = None) -> None:
    """Write a dict of arrays as safetensors, atomically."""
    from safetensors.numpy import save_file

    from sculptjax.io.atomic import atomic_path

    arrays = {k: np.ascontiguousarray(np.asarray(v)) for k, v in tensors.items()}
    with atomic_path(path) as tmp:
        save_file(arrays, str(tmp), metadata=metadata)


def find_safetensors(folder, stem: str, variant: Optional[str] = None) -> Optional[Tuple[List[Path], Path]]:
    """The safetensors files of ``stem`` (``model``, ``diffusion_pytorch_model``) in ``folder`` ->
    ``(files, where)``: one file, or the shards of its index (``where``); None when there are none.

    ``variant`` ('fp16') names the files ``save_pretrained(variant=...)`` writes: ``stem.fp16.safetensors``,
    or shards ``stem.fp16-0000k-of-0000n.safetensors`` listed in ``stem.safetensors.index.fp16.json``
    (diffusers and transformers put the variant before the index's ``.json``;
    ``stem.fp16.safetensors.index.json`` is read too). Raises WeightsError for an unreadable index.
    """
    folder = Path(folder)
    single = folder / (f"{stem}.{variant}.safetensors" if variant else f"{stem}.safetensors")
    if single.is_file():
        return [single], single
    names = ([f"{stem}.safetensors.index.{variant}.json", f"{stem}.{variant}.safetensors.index.json"] if variant
             else [f"{stem}.safetensors.index.json"])
    for index in (folder / n for n in names):
        if index.is_file():
            try:
                shards = sorted(set(json.loads(index.read_text())["weight_map"].values()))
            except (ValueError, KeyError, TypeError, AttributeError) as e:
                raise WeightsError(f"{index} is not a valid safetensors index: {e}") from None
            return [folder / f for f in shards], index
    return None


def load_weights(path, allow_pickle: bool = False, allow_nonfinite: bool | None = None) -> Dict[str, np.ndarray]:
    """Load safetensors, or (only with ``allow_pickle=True``) a torch pickle checkpoint.

    ``allow_nonfinite``: as for ``load_safetensors``."""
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
        out = {k: v.float().numpy() if v.dtype == torch.bfloat16 else v.numpy() for k, v in sd.items()}
        check_finite_weights(out, str(path), allow_nonfinite)
        return out
    return load_safetensors(path, allow_nonfinite)


def hf_cache_dir() -> Path:
    """The local Hugging Face hub cache: ``$HF_HUB_CACHE``, else ``$HF_HOME/hub``, else
    ``~/.cache/huggingface/hub`` (the folder is never created or filled by sculptjax)."""
    hub = os.environ.get("HF_HUB_CACHE")
    if hub:
        return Path(hub).expanduser()
    return Path(os.environ.get("HF_HOME", "~/.cache/huggingface")).expanduser() / "hub"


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
        repo = hf_cache_dir() / ("models--" + str(path_or_repo_id).replace("/", "--"))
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
