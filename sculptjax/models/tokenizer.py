"""The CLIP BPE tokenizer, read from a model folder's tokenizer files with the ``tokenizers`` library.

CLIP's tokenization (Radford et al. 2021; as transformers' ``CLIPTokenizer`` sets up the
``tokenizers`` pipeline): NFC normalisation, runs of whitespace -> one space, lower case; split into
words, contractions, single digits and punctuation runs; byte-level BPE with the word-end marker
``</w>``; then ``<|startoftext|> ... <|endoftext|>``, truncated to ``model_max_length`` (77) and padded
with the folder's pad token (``<|endoftext|>`` for SD's CLIP ViT-L, ``!`` for SDXL's OpenCLIP bigG).

A folder's ``tokenizer.json`` is used as is when present; otherwise ``vocab.json`` + ``merges.txt``
build the pipeline above. Prompts longer than the limit are truncated with a warning naming the
dropped text, as diffusers' pipelines do.
"""

from __future__ import annotations

import json
import logging
import warnings
from pathlib import Path
from typing import List, Optional, Sequence, Union

import numpy as np

from sculptjax.errors import ConfigError, MissingWeightsError

__all__ = ["CLIPTokenizer", "load_tokenizer"]

_log = logging.getLogger(__name__)

_SPLIT = r"""<\|startoftext\|>|<\|endoftext\|>|'s|'t|'re|'ve|'m|'ll|'d|[\p{L}]+|[\p{N}]|[^\s\p{L}\p{N}]+"""


def _token_str(v) -> Optional[str]:
    """A special token as written in tokenizer_config.json / special_tokens_map.json (str or dict)."""
    if v is None:
        return None
    if isinstance(v, dict):
        return v.get("content")
    return str(v)


class CLIPTokenizer:
    """Turns prompts into (B, max_length) int32 ids. Immutable after construction.

    Attributes: ``max_length`` (model_max_length), ``bos_id``, ``eos_id``, ``pad_id``, ``source``.
    """

    def __init__(self, backend, *, max_length: int, bos: str, eos: str, pad: str, source: str):
        self._tok = backend
        self.max_length = int(max_length)
        self.source = source
        ids = []
        for name, t in (("bos_token", bos), ("eos_token", eos), ("pad_token", pad)):
            i = backend.token_to_id(t)
            if i is None:
                raise ConfigError(f"{source}: {name} {t!r} is not in the vocabulary")
            ids.append(i)
        self.bos_id, self.eos_id, self.pad_id = ids
        self.bos_token, self.eos_token, self.pad_token = bos, eos, pad

    def _content_ids(self, text: str) -> List[int]:
        return self._tok.encode(text, add_special_tokens=False).ids

    def encode(self, prompt: str, max_length: Optional[int] = None, *, warn: bool = True) -> np.ndarray:
        """One prompt -> (max_length,) int32: [bos, tokens[:L-2], eos, pad...]."""
        L = self.max_length if max_length is None else int(max_length)
        if L < 2:
            raise ConfigError(f"tokenizer max_length {L} leaves no room for the start/end tokens")
        body = self._content_ids(prompt)
        if len(body) > L - 2:
            if warn:
                dropped = self.decode(body[L - 2:])
                msg = (f"The following part of your input was truncated because CLIP can only handle sequences "
                       f"up to {L} tokens ({self.source}): {dropped!r}")
                _log.warning(msg)
                warnings.warn(msg, stacklevel=3)
            body = body[:L - 2]
        ids = [self.bos_id] + body + [self.eos_id]
        ids += [self.pad_id] * (L - len(ids))
        return np.asarray(ids, np.int32)

    def __call__(self, prompts: Union[str, Sequence[str]], max_length: Optional[int] = None) -> np.ndarray:
        """Prompts -> (B, max_length) int32 ids (padding 'max_length', truncation on)."""
        if isinstance(prompts, str):
            prompts = [prompts]
        if not prompts:
            raise ConfigError("tokenizer: no prompts given")
        return np.stack([self.encode(p, max_length) for p in prompts])

    def decode(self, ids: Sequence[int]) -> str:
        """Token ids -> text (special tokens skipped, ``</w>`` turned into spaces)."""
        text = self._tok.decode([int(i) for i in ids], skip_special_tokens=True)
        return text.replace("</w>", " ").strip()


def _build_backend(vocab_file: Path, merges_file: Path, unk: str, specials: Sequence[str]):
    from tokenizers import Regex, Tokenizer, decoders, normalizers, pre_tokenizers
    from tokenizers.models import BPE

    vocab = json.loads(vocab_file.read_text(encoding="utf-8"))
    merges = []
    for line in merges_file.read_text(encoding="utf-8").splitlines():
        if not line.strip() or line.startswith("#version"):
            continue
        a, b = line.split()
        merges.append((a, b))
    tok = Tokenizer(BPE(vocab=vocab, merges=merges, dropout=None, continuing_subword_prefix="",
                        end_of_word_suffix="</w>", fuse_unk=False, unk_token=unk))
    tok.normalizer = normalizers.Sequence([normalizers.NFC(), normalizers.Replace(Regex(r"\s+"), " "),
                                           normalizers.Lowercase()])
    tok.pre_tokenizer = pre_tokenizers.Sequence([
        pre_tokenizers.Split(Regex(_SPLIT), behavior="removed", invert=True),
        pre_tokenizers.ByteLevel(add_prefix_space=False)])
    tok.decoder = decoders.ByteLevel()
    tok.add_special_tokens([s for s in specials if s])
    return tok


def load_tokenizer(path, subfolder: str = "tokenizer") -> CLIPTokenizer:
    """A CLIPTokenizer from a tokenizer folder (or a pipeline folder's ``subfolder``, or a repo id).

    Reads tokenizer_config.json / special_tokens_map.json for model_max_length and the special
    tokens, then tokenizer.json, or vocab.json + merges.txt.
    """
    from sculptjax.io.weights import resolve_model_dir

    root = resolve_model_dir(str(path))
    folder = root
    if not any((root / f).is_file() for f in ("tokenizer.json", "vocab.json")) and (root / subfolder).is_dir():
        folder = root / subfolder
    cfg = {}
    for name in ("special_tokens_map.json", "tokenizer_config.json"):
        p = folder / name
        if p.is_file():
            try:
                cfg.update(json.loads(p.read_text(encoding="utf-8")))
            except ValueError as e:
                raise ConfigError(f"{p} is not valid JSON: {e}") from None
    bos = _token_str(cfg.get("bos_token")) or "<|startoftext|>"
    eos = _token_str(cfg.get("eos_token")) or "<|endoftext|>"
    unk = _token_str(cfg.get("unk_token")) or "<|endoftext|>"
    pad = _token_str(cfg.get("pad_token")) or "<|endoftext|>"
    max_len = cfg.get("model_max_length", 77)
    if not isinstance(max_len, int) or max_len > 10 ** 6:  # transformers writes a huge int for "no limit"
        max_len = 77
    tj, vj, mt = folder / "tokenizer.json", folder / "vocab.json", folder / "merges.txt"
    if tj.is_file():
        from tokenizers import Tokenizer

        try:
            backend = Tokenizer.from_file(str(tj))
        except Exception as e:  # tokenizers raises its own Exception type for a bad file
            raise ConfigError(f"{tj} could not be read as a tokenizers file: {e}") from None
        backend.no_truncation()
        backend.no_padding()
        source = str(tj)
    elif vj.is_file() and mt.is_file():
        backend = _build_backend(vj, mt, unk, (bos, eos, unk, pad))
        source = str(vj)
    else:
        raise MissingWeightsError(f"{folder} has neither tokenizer.json nor vocab.json + merges.txt: "
                                  "not a CLIP tokenizer folder")
    return CLIPTokenizer(backend, max_length=max_len, bos=bos, eos=eos, pad=pad, source=source)
