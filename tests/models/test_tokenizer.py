"""CLIP tokenizer parity with transformers' CLIPTokenizer on a tiny BPE vocabulary trained here."""

import json
import warnings

import numpy as np
import pytest

from sculptjax.errors import MissingWeightsError
from sculptjax.models.tokenizer import load_tokenizer

CORPUS = ["a photo of a cat sitting on a red chair", "an astronaut riding a horse on the moon, 4k, detailed",
          "the creature raises its left arm", "café déjà vu – naïve façade", "don't we'll they're it's",
          "12345 numbers 67 and 8.9 dots", "a highly detailed photograph of a small clay figurine"] * 20


def _train(folder, pad="<|endoftext|>"):
    """Train a small CLIP-style BPE with the tokenizers library and write vocab.json + merges.txt."""
    from tokenizers import Regex, Tokenizer, normalizers, pre_tokenizers, trainers
    from tokenizers.models import BPE

    tok = Tokenizer(BPE(continuing_subword_prefix="", end_of_word_suffix="</w>", unk_token="<|endoftext|>"))
    tok.normalizer = normalizers.Sequence([normalizers.NFC(), normalizers.Replace(Regex(r"\s+"), " "),
                                           normalizers.Lowercase()])
    tok.pre_tokenizer = pre_tokenizers.Sequence([
        pre_tokenizers.Split(Regex(r"""'s|'t|'re|'ve|'m|'ll|'d|[\p{L}]+|[\p{N}]|[^\s\p{L}\p{N}]+"""),
                             behavior="removed", invert=True),
        pre_tokenizers.ByteLevel(add_prefix_space=False)])
    specials = ["!", "<|startoftext|>", "<|endoftext|>"]
    trainer = trainers.BpeTrainer(vocab_size=400, special_tokens=specials, end_of_word_suffix="</w>",
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet(), show_progress=False)
    tok.train_from_iterator(CORPUS, trainer)
    folder.mkdir(parents=True, exist_ok=True)
    tok.model.save(str(folder))
    (folder / "special_tokens_map.json").write_text(json.dumps(
        {"bos_token": "<|startoftext|>", "eos_token": "<|endoftext|>", "unk_token": "<|endoftext|>",
         "pad_token": {"content": pad, "lstrip": False, "normalized": False, "rstrip": False, "single_word": False}}))
    (folder / "tokenizer_config.json").write_text(json.dumps({"model_max_length": 20, "tokenizer_class": "CLIPTokenizer"}))
    return folder


PROMPTS = ["a photo of a cat", "An ASTRONAUT   riding\ta horse!!", "café – naïve, don't", "",
           "12345 detailed clay figurine of the creature raising its left arm on the moon at night", "🙂 zebra"]


@pytest.mark.parametrize("pad", ["<|endoftext|>", "!"])
def test_matches_transformers(tmp_path, pad):
    from transformers import CLIPTokenizer as HFTok

    folder = _train(tmp_path / "tok", pad=pad)
    ref = HFTok.from_pretrained(str(folder))
    ours = load_tokenizer(folder)
    assert ours.max_length == 20 and ours.pad_id == ref.pad_token_id
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        got = ours(PROMPTS)
    want = ref(PROMPTS, padding="max_length", max_length=20, truncation=True, return_tensors="np").input_ids
    np.testing.assert_array_equal(got, want)
    # the tokenizer.json transformers writes loads too and agrees
    ref.save_pretrained(str(tmp_path / "saved"))
    assert (tmp_path / "saved" / "tokenizer.json").is_file()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        np.testing.assert_array_equal(load_tokenizer(tmp_path / "saved")(PROMPTS), want)


def test_truncation_warns_with_dropped_text(tmp_path):
    ours = load_tokenizer(_train(tmp_path / "tok"))
    long = "a highly detailed photograph of a small clay figurine " * 3
    with pytest.warns(UserWarning, match="truncated.*figurine"):
        ids = ours(long)
    assert ids.shape == (1, 20) and ids[0, 0] == ours.bos_id and ids[0, -1] == ours.eos_id
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a short prompt must not warn
        short = ours("a cat")
    assert short[0, 0] == ours.bos_id and (short[0] == ours.eos_id).sum() >= 1
    assert ours.decode(ours("a photo of a cat")[0]) == "a photo of a cat"


def test_pipeline_subfolder_and_missing(tmp_path):
    _train(tmp_path / "pipe" / "tokenizer_2", pad="!")
    tok = load_tokenizer(tmp_path / "pipe", subfolder="tokenizer_2")
    assert tok.pad_token == "!"
    (tmp_path / "empty").mkdir()
    with pytest.raises(MissingWeightsError, match="empty"):
        load_tokenizer(tmp_path / "empty")
