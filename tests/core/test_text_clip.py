"""The CLIP text encoder backend, on a randomly initialised ViT-B/32 saved by the test.

open_clip needs torchvision, which lives in the optional venv (``bash scripts/setup_env.sh
--clip``); CI runs this file there.  In the main venv the file checks the clear error instead.
"""

import importlib.util

import pytest
import torch

from core.errors import TextEncoderError
from core.text import ClipEncoder, text_encoder

HAVE_OPEN_CLIP = importlib.util.find_spec("open_clip") is not None and importlib.util.find_spec("torchvision")


def test_missing_weights_are_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.delenv("DIFFPHASE_CLIP_WEIGHTS", raising=False)
    with pytest.raises(TextEncoderError, match="needs a ViT-B/32 weights file"):
        ClipEncoder()
    with pytest.raises(TextEncoderError, match="does not exist"):
        text_encoder("clip", weights=str(tmp_path / "nope.pt"))
    with pytest.raises(TextEncoderError, match="takes no weights file"):
        text_encoder("minilm", weights=str(tmp_path / "nope.pt"))


@pytest.mark.skipif(HAVE_OPEN_CLIP, reason="open_clip is installed here")
def test_without_open_clip_the_error_says_how_to_install(tmp_path):
    path = tmp_path / "w.pt"
    torch.save({"x": torch.zeros(1)}, path)
    with pytest.raises(TextEncoderError, match="setup_env.sh --clip"):
        ClipEncoder(str(path))


@pytest.fixture(scope="module")
def random_clip(tmp_path_factory):
    if not HAVE_OPEN_CLIP:
        pytest.skip("open_clip lives in the optional venv (bash scripts/setup_env.sh --clip)")
    import open_clip

    torch.manual_seed(0)
    model = open_clip.create_model("ViT-B-32", pretrained=None)
    path = tmp_path_factory.mktemp("clip") / "vit-b-32-random.pt"
    torch.save(model.state_dict(), path)
    return str(path)


def test_clip_encodes_prompts_offline(random_clip):
    enc = text_encoder("clip", weights=random_clip)
    assert text_encoder("clip", weights=random_clip) is enc  # shared and cached
    emb = enc.encode(["a person walks forward", "a person waves", "a person walks forward"])
    assert emb.shape == (3, 512) and emb.dtype == torch.float32
    torch.testing.assert_close(emb.norm(dim=-1), torch.ones(3))
    torch.testing.assert_close(emb[0], emb[2])
    assert not torch.allclose(emb[0], emb[1])


def test_clip_truncates_long_prompts_with_a_warning(random_clip):
    enc = text_encoder("clip", weights=random_clip)
    with pytest.warns(UserWarning, match="truncated"):
        out = enc.encode(["walk " * 100])
    assert out.shape == (1, 512)


def test_clip_refuses_a_file_of_another_model(tmp_path):
    if not HAVE_OPEN_CLIP:
        pytest.skip("open_clip lives in the optional venv")
    import open_clip

    other = open_clip.create_model("RN50", pretrained=None)
    path = tmp_path / "rn50.pt"
    torch.save(other.state_dict(), path)
    with pytest.raises(TextEncoderError, match="not a usable CLIP ViT-B-32"):
        ClipEncoder(str(path))
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00garbage")
    with pytest.raises(TextEncoderError, match="not a usable CLIP"):
        ClipEncoder(str(junk))
