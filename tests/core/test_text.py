"""The text-encoder interface, with the real pretrained MiniLM (loaded once, ~5 s)."""

import warnings

import pytest
import torch

from core.errors import PromptError, TextEncoderError
from core.text import check_prompt, text_encoder


@pytest.fixture(scope="module")
def minilm():
    return text_encoder("minilm")


def test_minilm_embeds_prompts_by_meaning(minilm):
    e = minilm.encode(["a person walks forward", "a man is walking straight ahead", "a person jumps"])
    assert e.shape == (3, 384) and e.dtype == torch.float32
    torch.testing.assert_close(e.norm(dim=-1), torch.ones(3))
    sim = e @ e.T
    assert sim[0, 1] > sim[0, 2] + 0.1  # STACK_FACTS: 0.68 vs 0.41


def test_cache_whitespace_and_shared_instance(minilm, monkeypatch):
    first = minilm.encode(["someone waves with the left hand"])
    calls = []
    real = minilm._encode
    monkeypatch.setattr(minilm, "_encode", lambda texts: calls.append(texts) or real(texts))
    again = minilm.encode(["  someone   waves with the left hand "])
    assert calls == [] and torch.equal(first, again)
    assert text_encoder("minilm") is minilm
    assert minilm.encode([]).shape == (0, 384)


def test_long_prompt_is_truncated_with_a_warning(minilm):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        e = minilm.encode(["walk " * 400])
    assert e.shape == (1, 384)
    assert any("truncated" in str(w.message) for w in caught)


def test_bad_prompts_and_unknown_encoder():
    for bad in ("", "   \n\t"):
        with pytest.raises(PromptError, match="empty"):
            check_prompt(bad)
    with pytest.raises(PromptError, match="must be text"):
        check_prompt(None)
    with pytest.raises(TextEncoderError, match="unknown text encoder 'glove'"):
        text_encoder("glove")
